"""Reading text strictly as UTF-8, plain names from data files, outputs kept inside their folder."""

from __future__ import annotations

import errno
from pathlib import Path

import pytest

from geoloc.io import (
    FormatError,
    OutputError,
    ensure_writable_folder,
    output_folder,
    output_path,
    plain_name,
    read_text_utf8,
)


def test_read_text_utf8_names_the_file_and_the_byte(tmp_path: Path) -> None:
    path = tmp_path / "split.txt"
    path.write_bytes("sequence1\nséquence2\n".encode() + b"seq\xff3\n")
    with pytest.raises(FormatError) as info:
        read_text_utf8(path)
    offset = len("sequence1\nséquence2\nseq".encode())
    assert str(info.value) == (f"{path}: line 3: not UTF-8 text: byte 0xff at byte offset {offset}")
    assert info.value.line == 3
    path.write_text("ok\r\nnext\n", newline="")
    assert read_text_utf8(path) == "ok\r\nnext\n"  # no newline translation
    with pytest.raises(FileNotFoundError):
        read_text_utf8(tmp_path / "missing.txt")


@pytest.mark.parametrize(
    ("name", "problem"),
    [
        ("..", "'..' is not a plain name"),
        (".", "'.' is not a plain name"),
        ("", "'' is not a plain name"),
        ("../outside", "'../outside' holds a path separator"),
        ("/etc", "'/etc' holds a path separator"),
        ("a/b", "'a/b' holds a path separator"),
        ("a\\b", r"'a\\\\b' holds a path separator"),
        ("a\0b", "holds a NUL"),
    ],
)
def test_plain_name_refuses_paths(name: str, problem: str) -> None:
    with pytest.raises(ValueError, match=problem):
        plain_name(name)


def test_plain_names_pass() -> None:
    for name in ("seq-01", "2014-06-26-08-53-56", "my sequence", ".hidden", "a..b"):
        assert plain_name(name) == name


def test_output_path_stays_inside_its_folder(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert output_path(out, "predictions", "seq-01.txt") == out / "predictions" / "seq-01.txt"
    for bad in ("../x.txt", "/tmp/x.txt", "a/../../x.txt"):
        with pytest.raises(OutputError, match="outside"):
            output_path(out, "predictions", bad)
    (tmp_path / "elsewhere").mkdir()
    out.mkdir()
    (out / "predictions").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(OutputError, match="outside"):
        output_path(out, "predictions", "seq-01.txt")


def test_ensure_writable_folder(tmp_path: Path, monkeypatch) -> None:
    assert ensure_writable_folder(tmp_path / "a" / "b", "--out") == tmp_path / "a" / "b"
    assert (tmp_path / "a" / "b").is_dir() and not list((tmp_path / "a" / "b").iterdir())
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputError, match=r"--out .*file/sub: .*file exists and is not a folder"):
        ensure_writable_folder(blocker / "sub", "--out")

    import geoloc.io.atomic as atomic

    def denied(*args, **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(atomic.tempfile, "TemporaryFile", denied)
    with pytest.raises(OutputError, match=r"--out .*: not writable \(Permission denied\)"):
        ensure_writable_folder(tmp_path / "a", "--out")


def test_output_folder_leaves_no_trace_when_the_work_fails(tmp_path: Path) -> None:
    target = tmp_path / "a" / "b"

    class Boom(Exception):
        pass

    with pytest.raises(Boom), output_folder(target, "--out"):
        raise Boom
    assert not (tmp_path / "a").exists()
    with pytest.raises(Boom), output_folder(target, "--out") as folder:
        (folder / "kept.txt").write_text("x")
        raise Boom
    assert (target / "kept.txt").is_file()
    (tmp_path / "mine").mkdir()
    with pytest.raises(Boom), output_folder(tmp_path / "mine", "--out"):
        raise Boom
    assert (tmp_path / "mine").is_dir()  # it was there before: never removed
