"""The simulated ToF camera's model: intrinsics, lens, modulation, noise, limits.

A camera is data, not code: :meth:`CameraModel.from_file` reads a TOML or JSON file whose keys are
the field names below (any subset; the rest keep the CamCube 3.0 defaults). The defaults are the
PMD CamCube 3.0 calibration published with MITK (``PMDCamCube3_camera.xml``) and the paper's
operating point (21 MHz modulation, 0.2 ms integration, 15 cm minimum range).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from plantnbv.common.cli_util import read_suffixed_table_file
from plantnbv.edge.sim.errors import CameraModelError

#: Speed of light in vacuum [m/s].
SPEED_OF_LIGHT_M_S = 299_792_458.0


@dataclass(frozen=True)
class CameraModel:
    """A continuous-wave ToF camera as the simulator renders it.

    Amplitude units are arbitrary "counts": a white (albedo 1) Lambertian surface seen frontally
    at 1 m for 1 ms of integration returns ``amplitude_gain``; returns scale with
    ``integration_time_s`` and ``albedo·cos(incidence)/r²``.

    Noise follows the shot-noise model of Lange & Seitz (2001): the pixel's phasor receives
    complex Gaussian noise with per-component σ_n = κ·sqrt(A + B) (A the signal amplitude, B the
    ambient/offset level ``ambient_offset``), so that the phase noise σ_φ ≈ σ_n / A falls as the
    amplitude rises (∝ 1/A when ambient-dominated, ∝ 1/sqrt(A) when signal-dominated). κ is set so
    that a pixel of amplitude ``amplitude_ref`` has depth noise ``depth_noise_at_ref_m``. A phase
    jitter floor ``phase_noise_floor_rad`` (modulation jitter, independent of the signal) adds to it.
    """

    name: str = "camcube3"
    width: int = 200  # [px]
    height: int = 200  # [px]
    fx: float = 273.14  # [px]
    fy: float = 273.49  # [px]
    cx: float = 107.87  # [px]
    cy: float = 98.38  # [px]
    distortion: tuple[float, float, float, float, float] = (-0.4867, 0.5539, 0.00222, -0.00301, 0.0)
    distortion_enabled: bool = True  # apply the Brown–Conrady lens model (k1, k2, p1, p2, k3)
    modulation_hz: float = 21e6  # [Hz] the paper's 21 MHz; 20 MHz is the CamCube default
    integration_time_s: float = 0.2e-3  # [s] the paper's 0.2 ms
    min_range_m: float = 0.15  # [m] returns nearer than this are invalid (NaN)
    supersample: int = 4  # sub-rays per pixel per axis (4 -> 4x4 = 16 rays)
    adaptive: bool = True  # supersample only pixels whose footprint is not one smooth surface
    amplitude_gain: float = 1000.0  # [counts] white Lambertian, frontal, 1 m, 1 ms
    amplitude_ref: float = 2500.0  # [counts] amplitude at which depth noise = depth_noise_at_ref_m
    depth_noise_at_ref_m: float = 1.0e-3  # [m] depth std at amplitude_ref (shot-noise part)
    ambient_offset: float = 500.0  # [counts] ambient light + offset B in the shot-noise term
    phase_noise_floor_rad: float = 2.0e-4  # [rad] signal-independent phase jitter
    low_amplitude_threshold: float = 100.0  # [counts] below this a pixel is flagged LOW_AMPLITUDE
    saturation_level: float = 20000.0  # [counts] above this a pixel saturates (flagged, clipped)
    scattering_enabled: bool = False  # lens/sensor scattering of bright returns over the image
    scattering_share: float = 0.02  # share of each pixel's phasor spread over the image
    scattering_sigma_px: float = 25.0  # [px] width of the broad scattering PSF (Gaussian)
    wrap_enabled: bool = True  # phase wraps at the unambiguous range c/(2f)
    mixed_depth_m: float = 0.005  # [m] a footprint spanning more than this is a mixed pixel (GT)

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> CameraModelError:
            return CameraModelError(
                f"camera model field {name}={getattr(self, name)!r}: expected {expected}"
            )

        if not (isinstance(self.width, int) and self.width > 0):
            raise bad("width", "a positive int")
        if not (isinstance(self.height, int) and self.height > 0):
            raise bad("height", "a positive int")
        for name in ("fx", "fy"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise bad(name, "a finite focal length > 0 px")
        for name in ("cx", "cy"):
            if not math.isfinite(getattr(self, name)):
                raise bad(name, "a finite principal point")
        d = tuple(float(x) for x in self.distortion)
        if len(d) != 5 or not all(math.isfinite(x) for x in d):
            raise bad("distortion", "5 finite coefficients (k1, k2, p1, p2, k3)")
        object.__setattr__(self, "distortion", d)
        if not (isinstance(self.supersample, int) and 1 <= self.supersample <= 16):
            raise bad("supersample", "an int in 1..16 (sub-rays per axis)")
        positive = (
            "modulation_hz",
            "integration_time_s",
            "amplitude_gain",
            "amplitude_ref",
            "depth_noise_at_ref_m",
            "saturation_level",
            "scattering_sigma_px",
            "mixed_depth_m",
        )
        for name in positive:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise bad(name, "a finite value > 0")
        non_negative = (
            "min_range_m",
            "ambient_offset",
            "phase_noise_floor_rad",
            "low_amplitude_threshold",
        )
        for name in non_negative:
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise bad(name, "a finite value >= 0")
        if not (0.0 <= self.scattering_share < 1.0):
            raise bad("scattering_share", "a share in [0, 1)")

    # ----------------------------------------------------------------- constructors
    @classmethod
    def camcube3(cls, **overrides: Any) -> CameraModel:
        """The PMD CamCube 3.0 at the paper's settings, with any field overridden.

        Raises:
            CameraModelError: an unknown field name or an invalid value.
        """
        unknown = set(overrides) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise CameraModelError(
                f"unknown camera model field(s) {sorted(unknown)}; expected some of "
                f"{[f.name for f in dataclasses.fields(cls)]}"
            )
        if "distortion" in overrides:
            overrides["distortion"] = tuple(overrides["distortion"])
        return cls(**overrides)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CameraModel:
        """Build from a mapping of field names (a ``[camera]`` table is also accepted)."""
        if "camera" in data and isinstance(data["camera"], dict):
            data = data["camera"]
        return cls.camcube3(**dict(data))

    @classmethod
    def from_file(cls, path: str | Path) -> CameraModel:
        """Read a camera model from a TOML or JSON file (field names as keys).

        Raises:
            CameraModelError: missing/unreadable file, unknown suffix, bad keys or values.
        """
        return cls.from_dict(read_suffixed_table_file(path, "camera", CameraModelError))

    def to_dict(self) -> dict[str, Any]:
        """Field names → values (JSON/TOML friendly)."""
        d = dataclasses.asdict(self)
        d["distortion"] = list(self.distortion)
        return d

    # ----------------------------------------------------------------- derived values
    @property
    def K(self) -> np.ndarray:
        """3×3 pinhole camera matrix (float64)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def distortion_coeffs(self) -> np.ndarray:
        """(5,) ``[k1, k2, p1, p2, k3]``, zeros when ``distortion_enabled`` is False."""
        if not self.distortion_enabled:
            return np.zeros(5)
        return np.array(self.distortion, dtype=np.float64)

    @property
    def unambiguous_range_m(self) -> float:
        """c / (2 f): the range at which the measured phase wraps around."""
        return SPEED_OF_LIGHT_M_S / (2.0 * self.modulation_hz)

    @property
    def phase_per_m(self) -> float:
        """dφ/dr = 4πf/c [rad/m] for the round trip."""
        return 4.0 * math.pi * self.modulation_hz / SPEED_OF_LIGHT_M_S

    @property
    def noise_kappa(self) -> float:
        """κ of σ_n = κ·sqrt(A + B) so that depth std at ``amplitude_ref`` is as configured."""
        sigma_phase_ref = self.depth_noise_at_ref_m * self.phase_per_m
        sigma_n_ref = sigma_phase_ref * self.amplitude_ref
        return sigma_n_ref / math.sqrt(self.amplitude_ref + self.ambient_offset)

    def depth_noise_std_m(self, amplitude: np.ndarray | float) -> np.ndarray:
        """Predicted depth std [m] at an amplitude (small-noise approximation)."""
        a = np.asarray(amplitude, dtype=np.float64)
        sigma_n = self.noise_kappa * np.sqrt(a + self.ambient_offset)
        sigma_phi = np.sqrt((sigma_n / np.maximum(a, 1e-12)) ** 2 + self.phase_noise_floor_rad**2)
        return sigma_phi / self.phase_per_m
