"""Visual perturbations of the robot's camera for E7 (illumination) and E8 (mud on the lens).

* :class:`Lighting` is PyBullet's TinyRenderer light model (ambient, diffuse and specular
  coefficients, light colour and direction). E7 switches the scene's light at a chosen step
  from :data:`NOMINAL_LIGHT` to a dimmer, warm "dusk" light: every pixel the camera renders
  changes, the road gets darker and tinted.
* :class:`MudPatches` are opaque, slightly textured brown blobs stuck to the camera lens
  (fixed in image coordinates), drawn over the rendered image from a chosen step on.
* :class:`VisualPerturbation` says which of the two starts when; ``RoadLoopEnv`` applies it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from rfwm.infra.errors import InputError


@dataclass(frozen=True)
class Lighting:
    """TinyRenderer light: coefficients in [0, 1] and ``color`` RGB in [0, 1] (it scales the
    diffuse term); ``None`` keeps the renderer's default, so ``Lighting()`` renders exactly
    as the nominal world (the light the models were trained under)."""

    ambient: float | None = None
    diffuse: float | None = None
    specular: float | None = None
    color: tuple[float, float, float] | None = None

    def render_kwargs(self) -> dict:
        kw = {
            "lightAmbientCoeff": self.ambient,
            "lightDiffuseCoeff": self.diffuse,
            "lightSpecularCoeff": self.specular,
            "lightColor": None if self.color is None else list(self.color),
        }
        return {k: v for k, v in kw.items() if v is not None}


NOMINAL_LIGHT = Lighting()
# E7: dusk. Dimmer (ambient and diffuse 0.3) and warm: the road's value falls from ~0.40 to
# ~0.20 and its saturation rises from ~0.03 to ~0.22, outside T_theta's road thresholds.
DUSK_LIGHT = Lighting(ambient=0.3, diffuse=0.3, color=(1.0, 0.7, 0.4))

MUD_RGB = (92, 64, 38)


@dataclass(frozen=True)
class MudPatches:
    """``count`` elliptical mud blobs on the lens, placed with ``seed``; each blob's semi-axes
    are ``radius`` * (0.7..1.3) of the image height. Centres fall within ``spread`` of the
    half-width around the centre column and between the fractions ``rows`` of the height
    (0 = top = far ahead of the robot). The default covers ~60% of the view: C-JEPA drives
    through smaller splashes (measured: 15-47% coverage did not stop it), so E8 uses one that
    does."""

    count: int = 8
    radius: float = 0.22
    spread: float = 1.0
    rows: tuple[float, float] = (0.1, 0.95)
    color: tuple[int, int, int] = MUD_RGB
    seed: int = 7

    def mask(self, height: int, width: int) -> np.ndarray:
        """Boolean ``(height, width)``: the covered pixels."""
        rng = np.random.default_rng(self.seed)
        yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
        out = np.zeros((height, width), dtype=bool)
        for _ in range(self.count):
            cy = rng.uniform(*self.rows) * height
            cx = width / 2 + rng.uniform(-self.spread, self.spread) * width / 2
            ry, rx = self.radius * height * rng.uniform(0.7, 1.3, size=2)
            ang = rng.uniform(0, np.pi)
            dy, dx = yy - cy, xx - cx
            u = (dx * np.cos(ang) + dy * np.sin(ang)) / rx
            v = (-dx * np.sin(ang) + dy * np.cos(ang)) / ry
            out |= u * u + v * v <= 1.0
        return out

    def apply(self, rgb: np.ndarray) -> np.ndarray:
        """The camera image ``(H, W, 3)`` uint8 with the mud drawn over it."""
        h, w = rgb.shape[:2]
        m = self.mask(h, w)
        out = rgb.copy()
        grain = np.random.default_rng(self.seed + 1).integers(-12, 13, size=(h, w, 1))
        mud = np.clip(np.asarray(self.color)[None, None, :] + grain, 0, 255).astype(np.uint8)
        out[m] = mud[m]
        return out


PERTURBATIONS = ("none", "illumination", "mud")


@dataclass(frozen=True)
class VisualPerturbation:
    """From step ``start`` on: ``kind`` = "illumination" renders with ``light``; "mud" draws
    ``mud`` over the camera image; "none" changes nothing."""

    kind: str = "none"
    start: int = 0
    light: Lighting = DUSK_LIGHT
    mud: MudPatches = field(default_factory=MudPatches)

    def __post_init__(self):
        if self.kind not in PERTURBATIONS:
            raise InputError(f"perturbation must be one of {', '.join(PERTURBATIONS)}, got {self.kind!r}")
        if self.start < 0:
            raise InputError(f"perturbation start must be >= 0, got {self.start}")

    def active(self, step: int) -> bool:
        return self.kind != "none" and step >= self.start

    def lighting(self, step: int) -> Lighting:
        return self.light if self.kind == "illumination" and step >= self.start else NOMINAL_LIGHT

    def camera(self, rgb: np.ndarray, step: int) -> np.ndarray:
        return self.mud.apply(rgb) if self.kind == "mud" and step >= self.start else rgb

    def to_dict(self) -> dict:
        return asdict(self)
