"""Same arguments and seed: byte-identical tables, images and points; another seed: another world."""

from __future__ import annotations

from pathlib import Path

from ego3rt.synth import generate, load_synth_config

SMALL = ["scenes=2", "val_scenes=1", "samples_per_scene=2", "image_size=[64, 36]", "blocks=[2, 2]"]


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_other_seed_other_world(tmp_path):
    """Also with scenes written by two worker processes."""
    a = _files(generate(tmp_path / "a", load_synth_config("tiny", SMALL)).dataroot)
    b = _files(generate(tmp_path / "b", load_synth_config("tiny", SMALL + ["workers=2"])).dataroot)  # forked scenes
    assert a.keys() == b.keys() and len(a) > 20
    assert all(a[name] == b[name] for name in a), [name for name in a if a[name] != b[name]]
    c = _files(generate(tmp_path / "c", load_synth_config("tiny", SMALL + ["seed=1"])).dataroot)
    for table in ("sample_annotation.json", "ego_pose.json"):
        assert a[f"v1.0-synth/{table}"] != c[f"v1.0-synth/{table}"]
    images = lambda files: [v for k, v in files.items() if k.endswith(".jpg")]  # noqa: E731
    assert all(x != y for x, y in zip(images(a), images(c)))
    assert a["maps/expansion/boston-seaport.json"] != c["maps/expansion/boston-seaport.json"]
