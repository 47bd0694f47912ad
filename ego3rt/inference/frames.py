"""A folder of a user's camera images -> frames, each a mapping camera name -> image file.

Three layouts, told apart by what the folder holds (camera names are the rig's)::

    DIR/<frame>/<CAMERA>.jpg      one folder per frame, one image per camera
    DIR/<CAMERA>/<frame>.jpg      one folder per camera, frames matched by file name (without suffix)
    DIR/<CAMERA>.jpg              a single frame

Images are .jpg, .jpeg or .png. A frame may lack some cameras (they are masked).
"""

from __future__ import annotations

from pathlib import Path

from ego3rt.errors import UserError

SUFFIXES = (".jpg", ".jpeg", ".png")


def _images(folder: Path) -> dict[str, Path]:
    return {p.stem: p for p in sorted(folder.iterdir()) if p.is_file() and p.suffix.lower() in SUFFIXES}


def find_frames(folder: str | Path, cameras: list[str]) -> list[tuple[str, dict[str, Path]]]:
    """[(frame name, {camera: image path})] sorted by frame name; UserError when no layout fits."""
    root = Path(folder)
    if not root.is_dir():
        raise UserError(f"--images {root}: not a folder")
    known = set(cameras)
    subfolders = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    flat = {name: path for name, path in _images(root).items() if name in known}
    if flat:
        return [(root.name, flat)]
    camera_folders = [p for p in subfolders if p.name in known]
    if camera_folders:
        by_frame: dict[str, dict[str, Path]] = {}
        for folder_ in camera_folders:
            for stem, path in _images(folder_).items():
                by_frame.setdefault(stem, {})[folder_.name] = path
        frames = sorted(by_frame.items())
    else:
        frames = [(p.name, {n: f for n, f in _images(p).items() if n in known}) for p in subfolders]
        frames = [(name, images) for name, images in frames if images]
    if not frames:
        raise UserError(f"--images {root}: no images named after the rig's cameras ({', '.join(cameras)}); expected "
                        f"DIR/<frame>/<CAMERA>.jpg, DIR/<CAMERA>/<frame>.jpg or DIR/<CAMERA>.jpg")
    return frames
