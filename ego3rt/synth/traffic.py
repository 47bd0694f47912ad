"""One scene's ego drive and agents, placed where they belong in the town.

The ego drives along a lane of a two-lane-per-direction road, turning at an intersection in
about half the scenes (:mod:`ego3rt.synth.routes`). Every scene has, near the ego: road works
in the opposite kerb lane (barriers, cones, a construction vehicle, workers), a truck with a
trailer that has just passed it, a bus ahead and a truck behind in its lane, a motorcyclist in
its other lane, cars (one in its other lane ahead, oncoming ones, some parked at its kerb), a
cyclist, pedestrians, parked bicycles and a motorcycle on the walkways.
Elsewhere: lanes of moving (some turning) or queued traffic, kerb parking, carparks (some
angled), pedestrians walking, standing or sitting on walkways and crossings, cyclists. Agents
that would collide (checked every 0.1 s) with the ego or an earlier agent are dropped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ego3rt.synth.agents import EGO_LWH, AgentList, Agents, moving_attribute, resolve_collisions
from ego3rt.synth.routes import EgoPath, lane_xy, straight_route, turn_path, turn_route
from ego3rt.synth.town import CROSSING_WIDTH, WALKWAY_WIDTH, Road, Segment, Town

KEY_FRAME_PERIOD = 0.5  # s (2 Hz)
NEAR = 75.0  # m: agents that never come this close to the ego are not spawned
PARKED_YAW_SD = math.radians(2.5)  # parked vehicles are not quite aligned with the kerb or slot
# Headings follow the habits of right-hand traffic, with exceptions: most agents face the way the
# traffic on their side of the road goes (lane traffic always; parked cycles, pedestrians walking on
# a walkway and workers mostly); cars park nose-in; standing pedestrians mostly face the road.
REVERSED = 0.2  # share of parked vehicles and cycles (reverse-parked) and of construction vehicles facing backwards
AGAINST = 0.2  # share of walkers and cyclists on walkways, and of workers, not keeping right
FACING_ROAD = 0.6  # share of standing pedestrians facing the road


def _turned(rng: np.random.Generator, yaw: float, p: float) -> float:
    """yaw, or yaw + pi with probability p."""
    return yaw + (math.pi if rng.random() < p else 0.0)


def _standing_yaw(rng: np.random.Generator, traffic_heading: float) -> float:
    """Facing the road (to the left of the traffic on this side) with FACING_ROAD, else any way."""
    if rng.random() < FACING_ROAD:
        return traffic_heading + math.pi / 2 + float(rng.normal(0.0, 0.3))
    return float(rng.uniform(-math.pi, math.pi))


@dataclass(frozen=True)
class SceneSpec:
    ego: EgoPath
    agents: Agents
    duration: float


def _segment_at(town: Town, road_index: int, s: float) -> Segment:
    segs = [seg for seg in town.segments if seg.road == road_index]
    return min(segs, key=lambda seg: 0.0 if seg.s0 <= s <= seg.s1 else min(abs(s - seg.s0), abs(s - seg.s1)))


def _works(out: AgentList, road: Road, seg: Segment, centre: float, direction: int) -> None:
    """Road works in the kerb lane (lane 1) of ``direction``, about 18 m long around s = centre."""
    rng = out.rng
    length = 18.0
    s0 = float(np.clip(centre - length / 2, seg.s0 + CROSSING_WIDTH + 3, seg.s1 - CROSSING_WIDTH - 3 - length))
    heading = road.heading(direction)
    centre_line = road.lane_offset(direction, 1)
    kerbward = np.sign(centre_line)
    inner = centre_line - kerbward * 1.3  # the barrier line, clear of the traffic in the next lane
    cv = out.size("construction_vehicle")
    out.add("construction_vehicle", road.point(s0 + length / 2, centre_line + kerbward * 0.8),  # half on the kerb
            _turned(rng, heading, REVERSED), 0.0, "vehicle.parked" if rng.random() < 0.7 else "vehicle.stopped", cv)
    for s in np.arange(s0 + 1.6, s0 + length - 1.0, 3.1):  # barriers face across the road: their w runs along it
        out.add("barrier", road.point(s, inner), heading + math.pi / 2, 0.0, "")
    for k, s in enumerate(np.linspace(s0 - 6.0, s0 - 0.5, 4)):  # a taper of cones before and after
        taper = centre_line + (inner - centre_line) * (k + 1) / 4
        out.add("traffic_cone", road.point(s, taper), float(rng.uniform(-math.pi, math.pi)), 0.0, "")
        out.add("traffic_cone", road.point(s0 + length + 0.5 + (s0 - 0.5 - s), taper), float(rng.uniform(-math.pi, math.pi)), 0.0, "")
    for end in (0, 1):  # a worker at each end of the site, beside the construction vehicle
        speed = float(rng.choice([0.0, 0.0, 0.7]))
        s = s0 + float(rng.uniform(1.5, 3.5)) if end == 0 else s0 + length - float(rng.uniform(1.5, 3.5))
        out.add("pedestrian", road.point(s, centre_line + float(rng.uniform(-0.5, 0.8)) * kerbward),
                _turned(rng, heading, AGAINST), speed, moving_attribute("pedestrian", speed, False))


def _walkway_people(out: AgentList, town: Town, rect: tuple[float, float, float, float], count: int) -> None:
    rng = out.rng
    x0, y0, x1, y1 = rect
    along_x = (x1 - x0) >= (y1 - y0)
    for _ in range(count):
        xy = (float(rng.uniform(x0 + 0.4, x1 - 0.4)), float(rng.uniform(y0 + 0.4, y1 - 0.4)))
        traffic = float(town.traffic_heading(np.array(xy)))
        kind = rng.random()
        if kind < 0.6:  # walking along the walkway, mostly keeping right
            yaw = (0.0 if along_x else math.pi / 2)
            yaw += 0.0 if math.cos(yaw - traffic) > 0 else math.pi
            speed = float(rng.uniform(0.8, 1.6))
            out.add("pedestrian", xy, _turned(rng, yaw, AGAINST), speed, "pedestrian.moving")
        elif kind < 0.88:
            out.add("pedestrian", xy, _standing_yaw(rng, traffic), 0.0, "pedestrian.standing")
        else:
            out.add("pedestrian", xy, float(rng.uniform(-math.pi, math.pi)), 0.0, "pedestrian.sitting_lying_down",
                    out.size("pedestrian", h=1.05))


def _parked_cycle(out: AgentList, road: Road, s: float, direction: int, name: str) -> None:
    """A bicycle or motorcycle without rider on the walkway by the kerb of ``direction``'s side."""
    off = road.lane_offset(direction, road.lanes - 1)
    across = np.sign(off) * (road.half_width + WALKWAY_WIDTH - 0.7)  # by the building side, clear of the riders
    out.add(name, road.point(s, across), _turned(out.rng, road.heading(direction), REVERSED), 0.0,
            "cycle.without_rider", out.size(name, h=1.1 if name == "bicycle" else 1.3))


def _lane_traffic(out: AgentList, town: Town, road: Road, seg: Segment, direction: int, lane: int, density: float) -> None:
    """Moving traffic, a queue at the next intersection, or (kerb lane) parked vehicles."""
    rng = out.rng
    heading = road.heading(direction)
    lo, hi = seg.s0 + CROSSING_WIDTH + 2.0, seg.s1 - CROSSING_WIDTH - 2.0
    mode = rng.choice(["moving", "queue", "parked"] if lane == road.lanes - 1 and road.lanes > 1 else ["moving", "moving", "queue"])
    if mode == "moving":
        speed = float(rng.uniform(3.0, 12.0))
        mix = (["car"] * 14 + ["truck", "truck", "bus", "motorcycle", "motorcycle", "bicycle", "trailer"])
        s = lo + float(rng.uniform(0, 10))
        while s < hi:
            name = str(rng.choice(mix))
            if name == "bicycle":  # a cyclist keeps to the kerb side of the lane at cycling speed
                if lane == road.lanes - 1:
                    out.add(name, lane_xy(road, s, direction, lane, 1.0), heading, min(speed, 5.0), "cycle.with_rider",
                            out.size("bicycle", h=1.7))
                s += 4.0 + float(rng.uniform(8, 30)) / density
                continue
            if name == "trailer":  # a truck pulling a trailer
                lwh = out.size("truck")
                s_truck = s + 12.3 / 2 + 0.6 + lwh[0] / 2
                if direction < 0:
                    s_truck = s - 12.3 / 2 - 0.6 - lwh[0] / 2
                out.add("truck", lane_xy(road, s_truck, direction, lane), heading, speed, "vehicle.moving", lwh)
            h = 1.6 if name == "motorcycle" else None
            attribute = "cycle.with_rider" if name == "motorcycle" else "vehicle.moving"
            turn = None
            if name in ("car", "motorcycle") and rng.random() < 0.4:  # kerb lane turns right, inner lane left
                right = lane == road.lanes - 1 and (road.lanes > 1 or rng.random() < 0.5)
                turn = turn_path(town, road, direction, lane, s, speed, out.times, right)
            if turn is not None:
                lwh = out.add_path(name, turn, attribute, out.size(name, h=h))
            else:
                lwh = out.add(name, lane_xy(road, s, direction, lane), heading, speed, attribute, out.size(name, h=h))
            s += lwh[0] + (20.0 if name == "trailer" else 0.0) + float(rng.uniform(6, 30)) / density
    elif mode == "queue":
        s_front = hi - 1.0 if direction > 0 else lo + 1.0
        for _ in range(int(rng.integers(1, 5))):
            name = str(rng.choice(["car"] * 6 + ["truck", "bus", "motorcycle"]))
            lwh = out.size(name, h=1.6 if name == "motorcycle" else None)
            centre = s_front - direction * lwh[0] / 2
            out.add(name, lane_xy(road, centre, direction, lane), heading, 0.0,
                    "cycle.with_rider" if name == "motorcycle" else "vehicle.stopped", lwh)
            s_front = centre - direction * (lwh[0] / 2 + float(rng.uniform(1.5, 3.5)))
    else:
        s = lo
        while s < hi:
            name = str(rng.choice(["car"] * 8 + ["truck", "trailer", "motorcycle"]))
            lwh = out.size(name, h=1.3 if name == "motorcycle" else None)
            if s + lwh[0] > hi:
                break
            out.add(name, lane_xy(road, s + lwh[0] / 2, direction, lane, 0.4), heading + float(rng.normal(0.0, PARKED_YAW_SD)),
                    0.0, "cycle.without_rider" if name == "motorcycle" else "vehicle.parked", lwh)
            s += lwh[0] + float(rng.uniform(1.0, 12.0)) / density


def _border_centres(town: Town, axis: int) -> tuple[float, float]:
    centres = [r.centre for r in town.roads if r.axis == axis]
    return min(centres), max(centres)


def build_scene(town: Town, rng: np.random.Generator, samples: int, density: float = 1.0) -> SceneSpec:
    duration = (samples - 1) * KEY_FRAME_PERIOD
    wide = [i for i, r in enumerate(town.roads) if r.lanes == 2]
    inner = [i for i in wide if town.roads[i].centre not in _border_centres(town, town.roads[i].axis)]
    ri = int(rng.choice(inner if inner and rng.random() < 0.8 else wide))
    road = town.roads[ri]
    direction, lane = int(rng.choice([1, -1])), int(rng.integers(2))
    speed = float(rng.uniform(4.0, 10.0))
    length = speed * duration
    s_start = float(rng.uniform(road.start + 40.0, road.end - 40.0 - length))
    if direction < 0:
        s_start += length
    ego_yaw = road.heading(direction)
    route = None
    if rng.random() < 0.5:  # turn at the next intersection, starting the turn 60 % into the scene
        route = turn_route(town, road, direction, lane, s_start, right=lane == 1)
        if route is not None:
            to_turn = float(np.dot(route.points[1] - route.points[0], [math.cos(ego_yaw), math.sin(ego_yaw)])) - 30.0
            s_start += direction * (to_turn - 0.6 * length)
            route = turn_route(town, road, direction, lane, s_start, right=lane == 1)
    s_mid = s_start + direction * length / 2
    ego = EgoPath(route or straight_route(road, direction, lane, s_start), 30.0, speed)

    out = AgentList(rng, duration)
    out.add_path("car", ego.route.poses(ego.s0 + speed * out.times), "vehicle.moving", np.array(EGO_LWH) + [2.0, 0.6, 0.0])
    seg = _segment_at(town, ri, s_mid)
    _works(out, road, seg, s_mid + direction * float(rng.uniform(4.0, 14.0)), -direction)
    # A truck pulling a trailer, oncoming in the inner lane, that has just passed the ego (so it
    # never hides the road works ahead).
    convoy_speed = float(rng.uniform(5.0, 9.0))
    s_next = s_start - direction * float(rng.uniform(21.0, 28.0))
    previous = 0.0
    for name, gap in (("truck", 0.0), ("trailer", 0.6)):
        lwh = out.size(name)
        s_next += direction * (previous / 2 + gap + lwh[0] / 2)
        out.add(name, lane_xy(road, s_next, -direction, 0), road.heading(-direction), convoy_speed, "vehicle.moving", lwh)
        previous = lwh[0]
    # A bus ahead in the ego's lane, a little faster than the ego (beside it, it would hide the works).
    s_bus = s_start + direction * float(rng.uniform(15.0, 25.0))
    out.add("bus", lane_xy(road, s_bus, direction, lane), ego_yaw, speed * float(rng.uniform(1.0, 1.1)), "vehicle.moving")
    # A truck following the ego in its lane (a trailer can hide its own truck from the ego).
    s_truck = s_start - direction * float(rng.uniform(13.0, 20.0))
    out.add("truck", lane_xy(road, s_truck, direction, lane), ego_yaw, speed * float(rng.uniform(0.92, 1.0)), "vehicle.moving")
    # A motorcyclist in the ego's other lane, catching up from behind.
    out.add("motorcycle", lane_xy(road, s_start - direction * float(rng.uniform(8.0, 16.0)), direction, 1 - lane), ego_yaw,
            speed * float(rng.uniform(1.0, 1.2)), "cycle.with_rider", out.size("motorcycle", h=1.6))
    # Everyday cars around the ego, as in any real frame (without them the staged trucks and bus took
    # the places near the ego and cars stood mostly 30-40 m away): one in the ego's other lane ahead,
    # oncoming ones in the opposite inner lane ahead (past the convoy), and, when the ego keeps to the
    # inner lane, cars parked at its kerb. Those that would collide with an earlier agent are dropped.
    out.add("car", lane_xy(road, s_start + direction * float(rng.uniform(6.0, 25.0)), direction, 1 - lane), ego_yaw,
            speed * float(rng.uniform(0.85, 1.05)), "vehicle.moving")
    s_oncoming = s_start + direction * float(rng.uniform(20.0, 35.0))
    for _ in range(int(rng.integers(1, 3))):
        out.add("car", lane_xy(road, s_oncoming, -direction, 0), road.heading(-direction), float(rng.uniform(5.0, 11.0)), "vehicle.moving")
        s_oncoming += direction * float(rng.uniform(12.0, 30.0))
    if lane == 0:
        for s_park in (s_mid - direction * float(rng.uniform(8.0, 30.0)), s_mid + direction * float(rng.uniform(8.0, 30.0))):
            out.add("car", lane_xy(road, s_park, direction, 1, 0.4), ego_yaw + float(rng.normal(0.0, PARKED_YAW_SD)), 0.0,
                    "vehicle.parked" if rng.random() < 0.7 else "vehicle.stopped")
    # A cyclist riding on the walkway, parked cycles by the kerb, people on both walkways.
    side = int(rng.choice([1, -1]))
    across = np.sign(road.lane_offset(side, 1)) * (road.half_width + 0.6)
    ride = side if rng.random() >= AGAINST else -side  # mostly keeping right
    out.add("bicycle", road.point(s_mid - ride * float(rng.uniform(0, 10)), across), road.heading(ride), float(rng.uniform(3.0, 4.5)),
            "cycle.with_rider", out.size("bicycle", h=1.7))
    for side in (1, -1):
        _parked_cycle(out, road, s_mid + float(rng.uniform(-12, 12)), side, "bicycle" if side > 0 else "motorcycle")
    _parked_cycle(out, road, s_mid + float(rng.uniform(-20, 20)), int(rng.choice([1, -1])), "bicycle")
    for side in (1, -1):
        across = np.sign(road.lane_offset(side, 1)) * (road.half_width + WALKWAY_WIDTH / 2)
        for _ in range(2):
            xy = road.point(s_mid + float(rng.uniform(-15, 15)), across + float(rng.uniform(-1, 1)))
            speed_p = float(rng.choice([0.0, 1.2]))
            yaw = _turned(rng, road.heading(side), AGAINST) if speed_p > 0 else _standing_yaw(rng, road.heading(side))
            out.add("pedestrian", xy, yaw, speed_p, moving_attribute("pedestrian", speed_p, False))

    for rect, axis in town.crossings:  # pedestrians on some crossings, walking across the road
        if rng.random() < 0.3 * density:
            x0, y0, x1, y1 = rect
            sign = float(rng.choice([1.0, -1.0]))
            yaw = (math.pi / 2 if axis == 0 else 0.0) + (0.0 if sign > 0 else math.pi)
            out.add("pedestrian", (float(rng.uniform(x0 + 0.5, x1 - 0.5)), float(rng.uniform(y0 + 0.5, y1 - 0.5))), yaw,
                    float(rng.uniform(0.9, 1.5)), "pedestrian.moving")
    for rect in town.walkways:
        length_m = max(rect[2] - rect[0], rect[3] - rect[1])
        _walkway_people(out, town, rect, int(rng.poisson(length_m / 30.0 * density)))
    for x, y, yaw in town.slots:
        if rng.random() < 0.55 * density:
            name = str(rng.choice(["car"] * 10 + ["truck", "trailer"]))
            lwh = out.size(name)
            if name != "trailer" and lwh[0] < 5.4:
                out.add(name, (x, y), _turned(rng, yaw, REVERSED) + float(rng.normal(0.0, PARKED_YAW_SD)), 0.0,
                        "vehicle.parked", lwh)
    for si, other in enumerate(town.segments):
        other_road = town.roads[other.road]
        for d in (1, -1):
            for k in range(other_road.lanes):
                if other.road == ri and (d == -direction) and (k == 0 or other == seg):
                    continue  # the convoy's lane and the road works' segment
                if other == seg and d == direction and k == 0 and lane == 1:
                    continue  # traffic beside the ego there would hide the road works
                _lane_traffic(out, town, other_road, other, d, k, density)

    fine = np.arange(0.0, duration + 1e-9, 0.1)  # collisions are checked every 0.1 s, not only at key frames
    agents = out.freeze()
    ego_xy = np.array([ego.pose(t)[:2] for t in fine])  # t 2
    dist = np.linalg.norm(agents.xy_at(fine) - ego_xy[:, None], axis=-1).min(axis=0)
    near = dist < NEAR
    near[0] = True
    agents = resolve_collisions(agents.subset(near), fine)
    return SceneSpec(ego, agents.subset(np.arange(len(agents)) > 0), duration)  # row 0 was the ego
