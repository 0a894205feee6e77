"""The knobs of the default field's puff model (:mod:`mbmarl.fields.synth`), in a module that
imports nothing heavy, so the command line shows them without numpy."""

from __future__ import annotations

from dataclasses import dataclass

from mbmarl.support.errors import InputError, require


@dataclass(frozen=True)
class PlumeConfig:
    """Knobs of the default field (SI units: metres, seconds). Defaults give the default field."""

    seed: int = 0
    extent: tuple[float, float, float] = (100.0, 100.0, 20.0)
    spacing: float = 2.0
    source: tuple[float, float, float] = (16.0, 50.0, 2.0)
    current: float = 0.12  # mean current speed at the surface [m/s]
    current_heading: float = 0.0  # radians, 0 = +x
    shear_bottom: float = 0.4  # current at the seabed as a fraction of the surface current
    meander_amplitude: float = 0.5  # radians
    meander_period: float = 400.0
    n_eddies: int = 6
    eddy_circulation: float = 6.0  # max |circulation| [m^2/s]
    eddy_core: tuple[float, float] = (5.0, 12.0)  # core radius range [m]
    eddy_drift: float = 0.25  # eddies drift with this fraction of the mean current
    release_interval: float = 2.0
    duration: float = 900.0
    dt: float = 1.0
    puff_sigma0: float = 0.5
    diffusivity: float = 0.01  # puff growth: sigma^2 = sigma0^2 + 2 K age  [m^2/s]
    turbulence: float = 0.1  # random-walk diffusivity of puff centres [m^2/s]
    rise_speed: float = 0.004  # buoyant rise of the gas [m/s]
    average_window: float = 120.0
    average_snapshots: int = 24
    threshold: float = 1e-3  # sensor detection threshold, relative to the maximum

    def validate(self) -> None:
        checks = {
            "spacing": self.spacing > 0,
            "extent": all(e >= 0 for e in self.extent) and max(self.extent) > 0,
            "duration": self.duration > 0,
            "dt": 0 < self.dt <= self.duration,
            "release_interval": self.release_interval > 0,
            "puff_sigma0": self.puff_sigma0 > 0,
            "diffusivity": self.diffusivity >= 0,
            "turbulence": self.turbulence >= 0,
            "average_snapshots": self.average_snapshots >= 1,
            "average_window": self.average_window >= 0,
            "threshold": 0 <= self.threshold < 1,
            "n_eddies": self.n_eddies >= 0,
        }
        require(checks, "plume", obj=self)
        if not all(0 <= s <= e for s, e in zip(self.source, self.extent, strict=True)):
            raise InputError(f"source {self.source} lies outside the box {self.extent}")
