"""What an agent's box looks like: colours painted per face, so that its class, its front and back
and (for vehicles) its lights can be told from one image, as on real data.

Coordinates are box-relative, ``rel = local / half`` in [-1, 1]^3: x along the heading (front at
+1), y to the left, z up. A hit lies on the face whose |rel| is 1::

              +z (top)
               |   front: +x (headlights, windscreen)     rear: -x (tail lights, rear window)
        rear --+-- front                                  left: +y, right: -y (bus doors: right,
               |                                                 the kerb side in right-hand traffic)

Vehicles: a windscreen and headlights at the front, a rear window (trucks and trailers: doors)
and tail lights at the back, side windows over the cabin only (set back from the bonnet; trucks
and construction vehicles: a cab at the front), bus doors on the right. Tail lights show the
vehicle's state: dim when parked, red when moving, bright with a third brake light when stopped
in traffic. Cyclists: a headlight ahead, a red lamp behind, the rider's face forward. Pedestrians:
a face at the front of the head, hair behind, a backpack on the back. Cones and barriers are the
same from both ends (the devkit ignores their heading).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Surface styles (one per solid). BUILDING..BARRIER keep their codes (the lidar's intensity table).
BUILDING, CAR, PEDESTRIAN, RIDER, CYCLE, CONE, BARRIER, TRUCK, BUS, TRAILER, CONSTRUCTION = range(11)
VEHICLE_STYLES = (CAR, TRUCK, BUS, TRAILER, CONSTRUCTION)
# Light states of an agent (vehicles and cycles): from its attribute.
OFF, DRIVING, BRAKING, PARKED = range(4)

GLASS = (0.10, 0.13, 0.17)
TYRE = (0.05, 0.05, 0.05)
DARK = (0.08, 0.08, 0.09)
HEADLIGHT = (0.98, 0.96, 0.84)
PLATE = (0.92, 0.92, 0.88)
AMBER = (1.00, 0.62, 0.10)
SKIN = (0.80, 0.62, 0.50)
HAIR = (0.13, 0.09, 0.06)
REFLECTOR_WHITE = (0.90, 0.90, 0.90)
TAIL = {OFF: (0.35, 0.05, 0.05), DRIVING: (0.80, 0.05, 0.04), BRAKING: (1.00, 0.20, 0.12), PARKED: (0.35, 0.05, 0.05)}


@dataclass(frozen=True)
class Faces:
    """Which face of its box each of P hits lies on, and the hit's box-relative position."""

    x: np.ndarray  # (P,) rel x, y, z
    y: np.ndarray
    z: np.ndarray
    front: np.ndarray  # (P,) bool
    rear: np.ndarray
    left: np.ndarray
    right: np.ndarray
    top: np.ndarray

    @property
    def side(self) -> np.ndarray:
        return self.left | self.right

    @staticmethod
    def of(rel: np.ndarray) -> "Faces":
        axis = np.abs(rel).argmax(-1)
        positive = np.take_along_axis(rel, axis[:, None], -1)[:, 0] > 0
        x, y, z = rel.T
        return Faces(x, y, z, (axis == 0) & positive, (axis == 0) & ~positive, (axis == 1) & positive,
                     (axis == 1) & ~positive, (axis == 2) & positive)


class _Painter:
    """colour (P, 3) painted in place, and which hits are lamps (``emissive``: not shaded by the sun)."""

    def __init__(self, colour: np.ndarray, faces: Faces, state: np.ndarray) -> None:
        self.colour, self.f, self.state = colour, faces, state
        self.emissive = np.zeros(len(colour), dtype=bool)

    def __call__(self, mask: np.ndarray, rgb, lamp: bool = False) -> None:
        if isinstance(rgb, dict):  # per light state
            for state, value in rgb.items():
                self(mask & (self.state == state), value, lamp)
            return
        self.colour[mask] = rgb
        self.emissive[mask] = lamp

    def tail_lights(self, on: np.ndarray, z0: float, z1: float, inner: float, outer: float = 0.95) -> None:
        f = self.f
        lamp = on & f.rear & (f.z > z0) & (f.z < z1) & (np.abs(f.y) > inner) & (np.abs(f.y) < outer)
        self(lamp, TAIL, lamp=True)
        brake = on & f.rear & (self.state == BRAKING) & (f.z > 0.82) & (f.z < 0.92) & (np.abs(f.y) < 0.2)
        self(brake, TAIL[BRAKING], lamp=True)  # the third, high-mounted brake light

    def headlights(self, on: np.ndarray, z0: float, z1: float, inner: float, outer: float = 0.92) -> None:
        f = self.f
        self(on & f.front & (f.z > z0) & (f.z < z1) & (np.abs(f.y) > inner) & (np.abs(f.y) < outer), HEADLIGHT, lamp=True)


def _car(p: _Painter, on: np.ndarray) -> None:
    f = p.f
    x, y, z = f.x, f.y, f.z
    p(on & f.side & (z > 0.25) & (z < 0.8) & (x > -0.75) & (x < 0.3), GLASS)  # cabin windows, behind the bonnet
    p(on & f.side & (z < -0.55) & (np.abs(np.abs(x) - 0.6) < 0.2), TYRE)
    p(on & f.front & (z > 0.25) & (z < 0.85) & (np.abs(y) < 0.88), GLASS)  # windscreen
    p(on & f.front & (z > -0.5) & (z < -0.15) & (np.abs(y) < 0.35), DARK)  # grille
    p.headlights(on, -0.45, -0.1, 0.5)
    p(on & f.rear & (z > 0.4) & (z < 0.8) & (np.abs(y) < 0.75), GLASS)  # rear window
    p(on & f.rear & (z > -0.6) & (z < -0.38) & (np.abs(y) < 0.25), PLATE)
    p.tail_lights(on, -0.3, 0.1, 0.55)
    p(on & f.top & (x > 0.3) & (x < 0.45), GLASS)  # the windscreen seen from above


def _truck(p: _Painter, on: np.ndarray, colour: np.ndarray) -> None:
    f = p.f
    x, y, z = f.x, f.y, f.z
    cab = on & (x > 0.55) & ~f.rear
    p.colour[cab] = colour[cab] * np.float32(0.55) + np.float32([0.02, 0.05, 0.18])  # a darker, bluish cab
    p(on & f.side & (x > 0.49) & (x < 0.55), DARK)  # the gap between cab and box
    p(cab & f.side & (x > 0.66) & (x < 0.94) & (z > 0.05) & (z < 0.55), GLASS)
    p(on & f.front & (z > 0.0) & (z < 0.6) & (np.abs(y) < 0.85), GLASS)
    p(on & f.front & (z < -0.8), DARK)  # bumper
    p.headlights(on, -0.75, -0.55, 0.55)
    p(on & f.rear & (np.abs(y) < 0.03) & (z > -0.75), DARK)  # the two cargo doors
    p.tail_lights(on, -0.85, -0.65, 0.6)
    p(on & f.side & (z < -0.6) & ((np.abs(x - 0.72) < 0.11) | (np.abs(x + 0.55) < 0.16)), TYRE)


def _bus(p: _Painter, on: np.ndarray) -> None:
    f = p.f
    x, y, z = f.x, f.y, f.z
    p(on & f.side & (z > 0.0) & (z < 0.6) & (np.abs(x) < 0.93), GLASS)  # the window band
    doors = (np.abs(x - 0.79) < 0.07) | (np.abs(x - 0.02) < 0.07)
    p(on & f.right & doors & (z > -0.85) & (z < 0.6), (0.20, 0.23, 0.26))  # doors on the kerb side
    p(on & f.front & (z > -0.3) & (z < 0.72) & (np.abs(y) < 0.9), GLASS)
    p(on & f.front & (z > 0.76) & (z < 0.93) & (np.abs(y) < 0.7), AMBER)  # destination display
    p.headlights(on, -0.72, -0.52, 0.6)
    p(on & f.rear & (z > 0.4) & (z < 0.7) & (np.abs(y) < 0.6), GLASS)
    p(on & f.rear & (z > -0.92) & (z < -0.62) & (np.abs(y) < 0.5), DARK)  # engine grille
    p.tail_lights(on, -0.72, -0.35, 0.7)
    p(on & f.side & (z < -0.65) & ((np.abs(x - 0.66) < 0.08) | (np.abs(x + 0.6) < 0.08)), TYRE)


def _trailer(p: _Painter, on: np.ndarray) -> None:
    f = p.f
    x, y, z = f.x, f.y, f.z
    p(on & f.side & (z < -0.72), DARK)  # side skirt
    p(on & f.side & (z < -0.68) & (x > -0.88) & (x < -0.52), TYRE)  # the axles at the back
    p(on & f.front & (z < -0.5) & (np.abs(y) < 0.3), DARK)  # coupling
    p(on & f.front & (z > 0.2) & (z < 0.85) & (np.abs(y) < 0.6), (0.24, 0.25, 0.27))  # refrigeration unit
    p(on & f.rear & (np.abs(y) < 0.03) & (z > -0.82), DARK)  # doors
    bar = on & f.rear & (z > -0.97) & (z < -0.86)
    p(bar & (np.floor((y + 1) * 4) % 2 == 0), TAIL[DRIVING])  # red/white under-run bar
    p(bar & (np.floor((y + 1) * 4) % 2 == 1), REFLECTOR_WHITE)
    p.tail_lights(on, -0.82, -0.66, 0.7)


def _construction(p: _Painter, on: np.ndarray) -> None:
    f = p.f
    x, y, z = f.x, f.y, f.z
    p(on & f.side & (x > 0.42) & (x < 0.92) & (z > -0.1) & (z < 0.75), GLASS)  # the cab at the front
    p(on & f.front & (z > -0.1) & (z < 0.8) & (np.abs(y) < 0.7), GLASS)
    p(on & f.front & (z < -0.45), (0.12, 0.12, 0.12))  # the bucket
    p.headlights(on, -0.42, -0.2, 0.6)
    chevron = on & f.rear & (z < -0.3)
    p(chevron & (np.floor((y + z) * 4) % 2 == 0), DARK)  # yellow-black warning stripes at the back
    p(chevron & (np.floor((y + z) * 4) % 2 == 1), (0.95, 0.80, 0.05))
    p.tail_lights(on, -0.25, -0.05, 0.7)
    p(on & f.side & (z < -0.4) & (np.abs(np.abs(x) - 0.6) < 0.25), TYRE)


def _head(p: _Painter, on: np.ndarray, face_from: float = 0.0) -> None:
    """A face at the front of the head, hair behind it and on top."""
    f = p.f
    p(on & (f.z > 0.75) & (f.front | (f.side & (f.x > face_from))), SKIN)
    p(on & (f.z > 0.75) & (f.rear | f.top | (f.side & (f.x <= face_from))), HAIR)


def _pedestrian(p: _Painter, on: np.ndarray, colour: np.ndarray) -> None:
    f = p.f
    _head(p, on)
    chest = on & f.front & (f.z > -0.1) & (f.z <= 0.75)
    p.colour[chest] = colour[chest] * np.float32(0.6) + np.float32(0.4)  # a lighter shirt front
    p(on & f.rear & (f.z > 0.05) & (f.z < 0.6) & (np.abs(f.y) < 0.6), (0.10, 0.10, 0.12))  # backpack
    p(on & (f.z < -0.1), (0.15, 0.15, 0.18))  # legs


def _cycle(p: _Painter, on: np.ndarray, rider: bool) -> None:
    f = p.f
    x, z = f.x, f.z
    p(on & f.side & (z < -0.3) & (np.abs(np.abs(x) - 0.62) < 0.3), TYRE)
    p(on & f.front & (z > -0.15) & (z < 0.1) & (np.abs(f.y) < 0.6), HEADLIGHT if rider else REFLECTOR_WHITE, lamp=rider)
    p(on & f.rear & (z > -0.25) & (z < 0.0) & (np.abs(f.y) < 0.6), TAIL[DRIVING] if rider else TAIL[PARKED], lamp=rider)
    if rider:
        _head(p, on, face_from=0.05)
    else:
        p(on & f.side & (x > 0.55) & (z > 0.3), DARK)  # handlebar
        p(on & f.side & (x > -0.5) & (x < -0.2) & (z > 0.5), DARK)  # saddle


def paint_agents(colour: np.ndarray, style: np.ndarray, state: np.ndarray, rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Colours (P, 3) of P hits on agents' boxes, and (P,) bool: the hit is a lit lamp (emits light,
    so the renderer does not shade it).

    colour (P, 3) base colours (the instance's); style (P,) surface styles; state (P,) light
    states; rel (P, 3) box-relative hit points.
    """
    colour = colour.copy()
    faces = Faces.of(rel)
    p = _Painter(colour, faces, state)
    base = colour.copy()
    _car(p, style == CAR)
    _truck(p, style == TRUCK, base)
    _bus(p, style == BUS)
    _trailer(p, style == TRAILER)
    _construction(p, style == CONSTRUCTION)
    _pedestrian(p, style == PEDESTRIAN, base)
    _cycle(p, style == RIDER, rider=True)
    _cycle(p, style == CYCLE, rider=False)
    p((style == CONE) & (np.abs(faces.z - 0.2) < 0.15), (0.95, 0.95, 0.95))  # reflective band
    p((style == BARRIER) & (np.floor(faces.y * 3) % 2 == 0), (0.90, 0.10, 0.08))  # stripes
    return colour, p.emissive


def paint_buildings(colour: np.ndarray, local: np.ndarray, half: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(P, 3) colours of P hits on buildings: rows of windows on the facades."""
    colour = colour.copy()
    side = np.abs(normal[:, 2]) < 0.5
    facade = np.where(np.abs(normal[:, 0]) > 0.5, local[:, 1], local[:, 0])
    z = local[:, 2] + half[:, 2]
    windows = side & (z > 2.0) & (facade % 3.2 > 1.0) & (facade % 3.2 < 2.4) & (z % 3.4 > 1.1) & (z % 3.4 < 2.5)
    colour[windows] = (0.20, 0.26, 0.32)
    return colour
