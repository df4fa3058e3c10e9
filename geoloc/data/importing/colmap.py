"""A COLMAP sparse model and its images folder as a :class:`~geoloc.data.importing.build.Capture`.

Every registered image of the model (``images.txt`` / ``images.bin``) is a frame, named as
the model names it (its path relative to the images folder COLMAP ran on) and posed by
inverting COLMAP's world-to-camera ``qvec``, ``tvec`` (:meth:`geoloc.io.ColmapModel.poses`).
Its camera's intrinsics are kept (``"source"``: model and named parameters; ``"pinhole"``:
``fx, fy, cx, cy`` with OpenCV pixel centres, COLMAP's principal point less 0.5;
``"distortion"``: :func:`distortion`) and its image must have the camera's size. A camera
with lens distortion (a fisheye model, or non-zero coefficients) is refused by the import
unless ``allow_distortion`` (see :mod:`~geoloc.data.importing.build`). A model with a
``points3D`` file also gives its 3D points and each image's triangulated 2D points
(:func:`geoloc.io.colmap_tracks.read_colmap_tracks`), which the import keeps in the scene's
``sfm/`` folder (:mod:`geoloc.data.importing.sfm`).

The images folder is listed (``.jpg``, ``.jpeg``, ``.png`` in any case, in sub-folders too):
images that COLMAP did not register have no pose; they are left out and listed under
``left_out -> unregistered`` in ``scene.json`` and counted in the summary, never dropped
silently. A registered image missing from the folder, or named by a path that leads outside
it (absolute, or with ``..``), is an error naming the model file and the line (or record) that
lists it.

Which function to use: :func:`import_colmap` (``geoloc import colmap``); :func:`read_capture`
for the :class:`Capture` alone.
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

from geoloc.data.importing.build import Capture, ImportOptions, ImportResult, build_scene
from geoloc.data.importing.grouping import CaptureFrame
from geoloc.io import FormatError, read_colmap_model
from geoloc.io.colmap import ColmapCamera, ModelFormat
from geoloc.io.colmap_tracks import read_colmap_tracks

__all__ = ["IMAGE_SUFFIXES", "distortion", "import_colmap", "list_images", "read_capture"]

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png"}


def list_images(folder: Path) -> list[str]:
    """The image files under ``folder`` (recursively) as ``/``-separated relative names."""
    return sorted(
        p.relative_to(folder).as_posix()
        for p in folder.rglob("*")
        if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()
    )


def distortion(camera: ColmapCamera) -> dict[str, Any] | None:
    """How ``camera`` departs from a pinhole, or None: ``projection`` (``"fisheye"`` for
    COLMAP's fisheye models, else ``"perspective"``) and its non-zero ``coefficients``."""
    params = camera.named_params()
    coefficients = {
        k: v
        for k, v in params.items()
        if k not in ("f", "fx", "fy", "cx", "cy")
        and v != 0
        # EUCM's beta shapes the projection only when alpha is not 0
        and not (camera.model == "EUCM" and k == "beta" and params["alpha"] == 0)
    }
    fisheye = "FISHEYE" in camera.model
    if not (fisheye or coefficients):
        return None
    return {"projection": "fisheye" if fisheye else "perspective", "coefficients": coefficients}


def _leaves_folder(name: str) -> bool:
    """Whether the relative name ``name`` is absolute or climbs out with ``..``."""
    posix, windows = PurePosixPath(name), PureWindowsPath(name)
    return posix.is_absolute() or bool(windows.drive or windows.root) or ".." in posix.parts


def read_capture(
    model: str | Path, images: str | Path, *, format: ModelFormat | None = None
) -> Capture:
    """The registered images of the COLMAP model in ``model`` with their files under ``images``."""
    images = Path(images)
    if not images.is_dir():
        raise FileNotFoundError(f"--images {images}: no such folder")
    m = read_colmap_model(model, format=format)
    images_file = m.path("images")
    if not m.images:
        raise FormatError(images_file, "the model has no registered images")
    frames = []
    for k, im in enumerate(m.images):
        path = images / im.name
        if _leaves_folder(im.name):
            raise FormatError(
                images_file,
                f"{im.where}: image {im.name}: the name leads outside --images {images} (an "
                "absolute path or '..'); COLMAP names images relative to the folder it ran on",
            )
        if not path.is_file():
            raise FormatError(
                images_file,
                f"{im.where}: image {im.name}: no such file {path} (is --images the folder "
                "COLMAP ran on?)",
            )
        cam = m.cameras[im.camera_id]
        frames.append(
            CaptureFrame(
                name=im.name,
                image=path,
                index=k,
                camera=str(im.camera_id),
                size=(cam.width, cam.height),
                source=images_file,
                where=im.where,
            )
        )
    registered = {im.name for im in m.images}
    unregistered = [n for n in list_images(images) if n not in registered]
    cameras = {
        str(cid): {
            "source": {
                "model": c.model,
                "width": c.width,
                "height": c.height,
                "params": c.named_params(),
            },
            "pinhole": c.pinhole(),
            "distortion": distortion(c),
        }
        for cid, c in m.cameras.items()
    }
    source = {
        "kind": "colmap",
        "model": str(Path(model).resolve()),
        "format": m.format,
        "images": str(images.resolve()),
        "cameras": len(m.cameras),
        "registered_images": len(m.images),
        "points3D": None if m.points3d is None else len(m.points3d),
    }
    conversion = {
        "poses": "COLMAP world-to-camera (qvec w x y z, tvec: x_c = R x_w + t) inverted to "
        "camera-to-world (R^T, -R^T t); COLMAP's camera is already x right, y down, z forward",
        "intrinsics": "pinhole cx, cy with OpenCV pixel centres: COLMAP's principal point less 0.5",
    }
    return Capture(
        frames=frames,
        poses=m.poses(),
        cameras=cameras,
        source=source,
        conversion=conversion,
        left_out={"unregistered": unregistered} if unregistered else {},
        sources=(Path(model), images),
        sfm=read_colmap_tracks(model, format=m.format) if m.path("points3D").is_file() else None,
    )


def import_colmap(
    model: str | Path,
    images: str | Path,
    out: str | Path,
    name: str,
    options: ImportOptions | None = None,
    *,
    format: ModelFormat | None = None,
) -> ImportResult:
    """Import the COLMAP model in ``model`` (``sparse/0``) as the scene ``out/name``."""
    return build_scene(read_capture(model, images, format=format), out, name, options)
