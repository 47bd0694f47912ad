"""Write a SynthWorld in the nuScenes on-disk format, atomically (temporary folder + rename).

    <dataroot>/<version>/{13 tables}.json, splits.json
    <dataroot>/samples/<CHANNEL>/<log>__<CHANNEL>__<timestamp>.jpg | .pcd.bin
    <dataroot>/maps/<token>.png                  (the map table's semantic prior)
    <dataroot>/maps/expansion/<location>.json    (the map expansion, version 1.3)
    <dataroot>/.ego3rt-synth.json               (marker: a folder ego3rt wrote, which --overwrite may replace)

``--overwrite`` replaces only a folder that holds the marker (or, written before the marker
existed, nothing but what ``ego3rt synth`` writes); any other non-empty folder is refused.
Temporary folders ``.<name>.partial-<pid>`` of processes that died (SIGKILL) are removed by the
next run; a full disk or a read-only folder is one line naming the path, with nothing left.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from ego3rt.forking import forked_pool
from ego3rt.interrupts import raise_if_interrupted
from ego3rt.outputs import os_refusal
from ego3rt.synth.config import SynthConfig
from ego3rt.synth.ground import semantic_prior
from ego3rt.synth.lidar import scan
from ego3rt.synth.map_writer import map_expansion
from ego3rt.synth.render import render_camera
from ego3rt.synth.tables import Tables, visibility_token, yaw_quaternion
from ego3rt.synth.target import MARKER, check_target, remove_stale_temporaries
from ego3rt.synth.world import STREAM_IMAGE, STREAM_LIDAR, SynthWorld, calibration_matrix, rng_for
from ego3rt.classes import ATTRIBUTES
from ego3rt.synth.agents import CATEGORY


@dataclass(frozen=True)
class World:
    """A generated dataset: load it with ``NuScenes(version, str(dataroot))``."""

    dataroot: Path
    version: str
    splits: dict[str, list[str]]


def render_sample_camera(world: SynthWorld, scene: int, sample: int, channel: str) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Render one camera of one sample: rgb (H, W, 3) uint8, ids (H, W) int32 and the annotation
    token of each id (ids index that list; -1 means no annotation)."""
    cams = [c.channel for c in world.rig.cameras]
    if channel not in cams:
        raise ValueError(f"channel: expected one of {cams}, got {channel!r}")
    cam_index = cams.index(channel)
    rgb, ids, _ = _render(world, scene, sample, cam_index)
    tables = Tables(str(world.cfg.seed))
    tokens = [tables.token("sample_annotation", scene, i, sample) for i in range(len(world.scene(scene).agents))]
    return rgb, ids, tokens


def _render(world: SynthWorld, scene: int, sample: int, cam_index: int):
    cal = world.rig.cameras[cam_index]
    time = world.sensor_time(sample, cal.timestamp_offset_us)
    global_from_cam = world.ego_pose(scene, time) @ calibration_matrix(cal)
    rng = rng_for(world.cfg, STREAM_IMAGE, scene, sample, cam_index)
    return render_camera(world.solids(scene, sample), np.array(cal.intrinsic), global_from_cam, world.cfg.image_size, rng,
                         world.cfg.image_noise)


def _write_scene(world: SynthWorld, tables: Tables, root: Path, scene: int, cal_tokens: dict[str, str], log: str) -> str:
    cfg, rig = world.cfg, world.rig
    spec = world.scene(scene)
    n_agents, n_samples = len(spec.agents), cfg.samples_per_scene
    logfile = f"synth{cfg.seed}-{world.scene_name(scene)}"
    scene_token = tables.token("scene", scene)
    samples = [tables.add("sample", token=tables.token("sample", scene, k), timestamp=world.lidar_timestamp(scene, k),
                          prev="", next="", scene_token=scene_token) for k in range(n_samples)]
    chains: dict[str, list[dict]] = {c.channel: [] for c in rig.cameras + (rig.lidar,)}
    visible = np.zeros((n_samples, n_agents))
    coverage = np.zeros((n_samples, n_agents))
    lidar_pts = np.zeros((n_samples, n_agents), dtype=np.int64)

    def sample_data(k: int, cal, filename: str, fileformat: str, width: int, height: int) -> None:
        timestamp = world.lidar_timestamp(scene, k) + cal.timestamp_offset_us
        pose = world.ego_pose(scene, world.sensor_time(k, cal.timestamp_offset_us))
        pose_token = tables.add("ego_pose", token=tables.token("ego_pose", scene, k, cal.channel), timestamp=timestamp,
                                rotation=yaw_quaternion(float(np.arctan2(pose[1, 0], pose[0, 0]))), translation=list(pose[:3, 3]))
        tables.add("sample_data", token=tables.token("sample_data", scene, k, cal.channel), sample_token=samples[k],
                   ego_pose_token=pose_token, calibrated_sensor_token=cal_tokens[cal.channel], timestamp=timestamp,
                   fileformat=fileformat, is_key_frame=True, height=height, width=width, filename=filename, prev="", next="")
        chains[cal.channel].append(tables.records["sample_data"][-1])

    for k in range(n_samples):
        solids = world.solids(scene, k)
        ts = world.lidar_timestamp(scene, k)
        for ci, cal in enumerate(rig.cameras):
            rgb, ids, cov = _render(world, scene, k, ci)
            filename = f"samples/{cal.channel}/{logfile}__{cal.channel}__{ts + cal.timestamp_offset_us}.jpg"
            (root / filename).parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(rgb).save(root / filename, quality=cfg.jpeg_quality)
            visible[k] += np.bincount(ids[ids >= 0], minlength=n_agents)[:n_agents]
            coverage[k] += cov
            sample_data(k, cal, filename, "jpg", *cfg.image_size)
        global_from_lidar = world.ego_pose(scene, world.sensor_time(k, 0)) @ calibration_matrix(rig.lidar)
        points, lidar_pts[k] = scan(solids, global_from_lidar, cfg.lidar_beams, cfg.lidar_azimuth_steps, cfg.lidar_max_range,
                                    rng_for(cfg, STREAM_LIDAR, scene, k))
        filename = f"samples/LIDAR_TOP/{logfile}__LIDAR_TOP__{ts}.pcd.bin"
        (root / filename).parent.mkdir(parents=True, exist_ok=True)
        (root / filename).write_bytes(points.tobytes())  # not tofile: a full disk is then an OSError with its cause
        sample_data(k, rig.lidar, filename, "pcd", 0, 0)
    for chain in chains.values():
        tables.link("sample_data", chain)
    tables.link("sample", tables.records["sample"][-n_samples:])

    agents = spec.agents
    names = agents.class_names()
    for i in range(n_agents):
        anns = []
        instance_token = tables.token("instance", scene, i)
        for k in range(n_samples):
            box = agents.boxes_at(k * 0.5)[i]
            fraction = visible[k, i] / coverage[k, i] if coverage[k, i] > 0 else 0.0
            attr = agents.attribute[i]
            tables.add("sample_annotation", token=tables.token("sample_annotation", scene, i, k), sample_token=samples[k],
                       instance_token=instance_token, visibility_token=visibility_token(fraction),
                       attribute_tokens=[tables.attribute_token(ATTRIBUTES[attr])] if attr >= 0 else [],
                       translation=[float(box[0]), float(box[1]), float(box[2])], size=[float(box[4]), float(box[3]), float(box[5])],
                       rotation=yaw_quaternion(float(box[6])), prev="", next="",
                       num_lidar_pts=int(lidar_pts[k, i]), num_radar_pts=0)
            anns.append(tables.records["sample_annotation"][-1])
        tables.link("sample_annotation", anns)
        tables.add("instance", token=instance_token, category_token=tables.category_token(CATEGORY[names[i]]),
                   nbr_annotations=n_samples, first_annotation_token=anns[0]["token"], last_annotation_token=anns[-1]["token"])
    tables.add("scene", token=scene_token, log_token=log, nbr_samples=n_samples, first_sample_token=samples[0],
               last_sample_token=samples[-1], name=world.scene_name(scene),
               description=f"synthetic town drive, seed {cfg.seed}, {n_agents} agents")
    return world.scene_name(scene)


_FORKED: tuple | None = None  # (world, root, cal_tokens, logs) inherited by forked workers


def _scene_job(scene: int) -> tuple[str, dict[str, list[dict]]]:
    world, root, cal_tokens, logs = _FORKED
    tables = Tables(str(world.cfg.seed))
    name = _write_scene(world, tables, root, scene, cal_tokens, logs[scene])
    return name, tables.records


def _scenes_in_parallel(world: SynthWorld, root: Path, cal_tokens: dict[str, str], logs: list[str]):
    """(scene name, its table records) per scene, in scene order, from cfg.workers forked processes.

    Every scene draws from its own random streams, so the bytes do not depend on the workers.
    """
    global _FORKED
    world.prepare()
    _FORKED = (world, root, cal_tokens, logs)
    try:
        workers = min(world.cfg.workers, world.cfg.scenes)
        if workers <= 1 or "fork" not in multiprocessing.get_all_start_methods():
            yield from map(_scene_job, range(world.cfg.scenes))
            return
        with forked_pool(workers) as pool:
            yield from pool.imap(_scene_job, range(world.cfg.scenes))
    finally:
        _FORKED = None


def _write(root: Path, cfg: SynthConfig, world: SynthWorld) -> dict[str, list[str]]:
    tables = Tables(str(cfg.seed))
    tables.add_vocabularies()
    cal_tokens = tables.add_sensors(world.rig)
    logs = [tables.add("log", token=tables.token("log", i), logfile=f"synth{cfg.seed}-{world.scene_name(i)}", vehicle="n008",
                       date_captured="2018-08-01", location=cfg.map_location) for i in range(cfg.scenes)]
    names = []
    for name, records in _scenes_in_parallel(world, root, cal_tokens, logs):
        names.append(name)
        for table, rows in records.items():
            tables.records[table] += rows
    map_token = tables.token("map", cfg.map_location)
    (root / "maps" / "expansion").mkdir(parents=True, exist_ok=True)
    mask, _ = semantic_prior(world.ground)
    Image.fromarray(mask).save(root / "maps" / f"{map_token}.png", optimize=False)
    tables.add("map", token=map_token, log_tokens=logs, category="semantic_prior", filename=f"maps/{map_token}.png")
    expansion = map_expansion(world.town, cfg.map_location, str(cfg.seed))
    (root / "maps" / "expansion" / f"{cfg.map_location}.json").write_text(json.dumps(expansion))
    splits = {name: [names[i] for i in idx] for name, idx in cfg.split_scene_indices.items()}
    tables.write(root / cfg.version)
    (root / cfg.version / "splits.json").write_text(json.dumps(splits, indent=1))
    (root / MARKER).write_text(json.dumps({"format": "ego3rt-synth", "version": cfg.version, "seed": cfg.seed}) + "\n")
    return splits


def generate(out_dir: Path, cfg: SynthConfig, overwrite: bool = False) -> World:
    """Generate the dataset of ``cfg`` into ``out_dir`` (absent or empty, or any folder with overwrite).

    Written into a temporary sibling folder and renamed at the end, so an interrupted run leaves
    no dataset that looks complete. Same cfg, same bytes.
    """
    out_dir = Path(out_dir)
    check_target(out_dir, overwrite)
    world = SynthWorld(cfg)
    _ = world.rig  # a bad rig file fails here, before anything is written
    for name, scenes in cfg.split_scene_indices.items():
        if not scenes:
            warnings.warn(f"split {name}: has no scenes ({cfg.scenes} scenes, val_scenes={cfg.val_scenes}); "
                          f"training with evaluations on it will be refused", stacklevel=2)
    remove_stale_temporaries(out_dir)
    tmp = out_dir.parent / f".{out_dir.name}.partial-{os.getpid()}"
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        splits = _write(tmp, cfg, world)
        raise_if_interrupted()  # a Ctrl-C whose exception was swallowed still stops the rename
        if out_dir.exists():
            trash = out_dir.parent / f".{out_dir.name}.old-{os.getpid()}"
            out_dir.rename(trash)
            tmp.rename(out_dir)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            tmp.rename(out_dir)
    except OSError as error:
        shutil.rmtree(tmp, ignore_errors=True)
        raise os_refusal(error, out_dir, "write the dataset") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return World(out_dir, cfg.version, splits)
