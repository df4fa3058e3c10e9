"""geoloc.io: files on disk, written atomically, in the formats geoloc shares with other tools.

It sits just above :mod:`geoloc.geometry` (poses cross the file boundary through it) and below
every other layer; it imports nothing else of geoloc.

Conventions (the details are in each module's docstring):

- Every file geoloc writes appears complete under its name or not at all: a hidden
  temporary file in the same folder, fsynced, then renamed (:mod:`geoloc.io.atomic`).
- Poses in files are camera-to-world, metres, quaternion ``x y z w``, as in memory; a format
  that stores something else converts at its reader and writer.
- A file that breaks its format raises :class:`FormatError`, ``"PATH: line N: problem"``.

Which function to use:

- text, bytes, JSON: :func:`write_text`, :func:`write_bytes`, :func:`write_json`
- through another library's writer (``torch.save``, ``np.savez``, ``savefig``):
  :func:`atomic_open`; a whole folder: :func:`atomic_directory`; what killed writers left:
  :func:`remove_temporaries`
- TUM trajectories ``timestamp tx ty tz qx qy qz qw``: :func:`read_tum`, :func:`write_tum`
  (:mod:`geoloc.io.tum` states the rules); one stamp: :func:`parse_stamp`, :func:`format_stamp`
- COLMAP sparse models (text or binary): :func:`read_colmap_model` (:mod:`geoloc.io.colmap`)
- nerfstudio / instant-ngp ``transforms.json``: :func:`read_transforms` (:mod:`geoloc.io.transforms`)
- hloc-style pose lists ``name qw qx qy qz tx ty tz``: :func:`read_pose_list`
  (:mod:`geoloc.io.pose_list`)
- any text file a user gives (split lists, pose files, configs): :func:`read_text_utf8`
- a name read from a data file that becomes a file or folder name: :func:`plain_name`; an
  output file inside its results folder: :func:`output_path`; the folder itself, checked
  before the work: :func:`ensure_writable_folder` (:func:`output_folder` also removes it again
  when the work fails before writing into it)
"""

from geoloc.io.atomic import (
    atomic_directory,
    atomic_open,
    ensure_writable_folder,
    fsync_path,
    output_folder,
    remove_temporaries,
    write_bytes,
    write_json,
    write_text,
)
from geoloc.io.colmap import ColmapModel, read_colmap_model
from geoloc.io.errors import FormatError, OutputError
from geoloc.io.paths import output_path, plain_name
from geoloc.io.pose_list import looks_like_pose_list, read_pose_list
from geoloc.io.text import read_text_utf8
from geoloc.io.transforms import TransformsFile, read_transforms
from geoloc.io.tum import NORM_TOLERANCE, StampUnit, format_stamp, parse_stamp, read_tum, write_tum

__all__ = [
    "NORM_TOLERANCE",
    "ColmapModel",
    "FormatError",
    "OutputError",
    "StampUnit",
    "TransformsFile",
    "atomic_directory",
    "atomic_open",
    "ensure_writable_folder",
    "format_stamp",
    "fsync_path",
    "looks_like_pose_list",
    "output_folder",
    "output_path",
    "parse_stamp",
    "plain_name",
    "read_colmap_model",
    "read_pose_list",
    "read_text_utf8",
    "read_transforms",
    "read_tum",
    "remove_temporaries",
    "write_bytes",
    "write_json",
    "write_text",
    "write_tum",
]
