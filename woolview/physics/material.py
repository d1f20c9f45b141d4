"""Material and solver parameters of the fracture simulation, typed and validated.

:class:`MaterialParams` holds what the thesis fits with CMA-ES (section 5.4: Young's
modulus, fibre scale, viscosity, inextensibility, critical stress) and the rest of
the AnisoMPM model (Wolper et al. 2020); :class:`SolverSettings` holds the numerics
that are not material (time step, grid resolution).  Both load from JSON, every
field has SI units and bounds, and a bad value raises :class:`ConfigError` with a
one-line message.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ..core.errors import ConfigError


class _Params(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


class MaterialParams(_Params):
    """The fleece as an AnisoMPM material.

    Elasticity is the QR-based anisotropic model of Jiang et al. (2017) as AnisoMPM
    uses it: the deformation gradient in the fibre frame, ``F D = Q R``, is penalised
    through ``R``: fibre stretch ``r11``, shear along the fibre ``r1j`` and cross-fibre
    stretch ``rjj``, plus a volume term.  Damage is the anisotropic phase field of
    AnisoMPM (driving force from the tensile part of the Cauchy stress seen through
    the structural tensor ``A = I + alpha a a^T``).
    """

    youngs_modulus: float = Field(
        4.0e3, gt=0.0, le=1.0e9,
        description="Young's modulus E of the fleece mat, Pa (loose wool: a few kPa)",
    )
    poisson_ratio: float = Field(
        0.3, ge=0.0, le=0.45,
        description="Poisson ratio nu, dimensionless (0.45 at most: explicit MPM locks above)",
    )
    density: float = Field(
        80.0, gt=0.0, le=2000.0,
        description="density rho of the fleece mat, kg/m^3 (greasy fleece: 50-150)",
    )
    fibre_scale: float = Field(
        10.0, ge=0.0, le=1000.0,
        description="fibre stiffness scale gamma: fibre-stretch stiffness = gamma * mu "
        "(1: isotropic; AnisoMPM's setExtraFiberStiffness)",
    )
    inextensibility: float = Field(
        0.0, ge=0.0, le=50.0,
        description="fibre stiffening rho_f, dimensionless: fibre tension grows as "
        "gamma*mu*(s-1)*(1 + rho_f*(s-1)) for fibre stretch s > 1 (0: linear fibres)",
    )
    fibre_degradation: float = Field(
        1.0, ge=0.0, le=1.0,
        description="how much damage softens the fibre-stretch term, 0..1 (AnisoMPM: 0, "
        "fibres never soften; wool staples are short, so the default is 1)",
    )
    alpha: float = Field(
        -0.9, ge=-1.0, le=100.0,
        description="structural-tensor weight alpha of A = I + alpha a a^T, "
        "dimensionless: -1 makes stress along the fibre drive no damage",
    )
    sigma_crit: float = Field(
        250.0, gt=0.0, le=1.0e9,
        description="critical stress sigma_crit: damage grows where the structural "
        "contraction of the tensile Cauchy stress exceeds it, Pa",
    )
    l0: float = Field(
        0.004, gt=0.0, le=1.0,
        description="phase-field length scale l0 (crack width), m",
    )
    eta: float = Field(
        0.1, gt=0.0, le=1.0e3,
        description="damage viscosity eta (the thesis's 'viscosity'): damage rate is "
        "1/eta times the excess driving force, s",
    )
    zeta: float = Field(
        1.0, gt=0.0, le=1.0e3,
        description="damage driving-force scale zeta, dimensionless",
    )
    residual: float = Field(
        0.01, ge=0.0, lt=1.0,
        description="residual stiffness k of fully damaged wool: g(d) = (1-d)^2 (1-k) + k",
    )
    viscosity: float = Field(
        1.0, ge=0.0, le=1.0e5,
        description="Kelvin-Voigt viscosity of the mat (internal friction: a pulled "
        "fleece does not ring), Pa*s",
    )
    damping: float = Field(
        0.0, ge=0.0, le=1.0e3,
        description="velocity damping (air drag), 1/s",
    )
    friction: float = Field(
        0.4, ge=0.0, le=2.0,
        description="Coulomb friction coefficient between the wool and the rig's table",
    )
    gravity: float = Field(9.81, ge=0.0, le=100.0, description="gravity, m/s^2")

    # ---- derived quantities -------------------------------------------------
    @property
    def shear_modulus(self) -> float:
        """Lamé mu = E / (2 (1 + nu)), Pa."""
        return self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))

    def lame_lambda(self, *, plane_stress: bool) -> float:
        """Lamé lambda in Pa; under plane stress ``E nu / (1 - nu^2)``."""
        e, nu = self.youngs_modulus, self.poisson_ratio
        if plane_stress:
            return e * nu / (1.0 - nu * nu)
        return e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))

    def wave_speed(self, *, plane_stress: bool) -> float:
        """Fastest elastic wave speed of the QR model, m/s (for the CFL time step).

        The fibre stiffness is taken at 50% fibre stretch so that the stiffening of
        ``inextensibility`` stays inside the step the solver picks.
        """
        mu = self.shear_modulus
        fibre = self.fibre_scale * mu * (1.0 + 1.0 * self.inextensibility)
        modulus = max(fibre, mu) + self.lame_lambda(plane_stress=plane_stress)
        return math.sqrt(modulus / self.density)

    def to_json(self) -> str:
        return self.model_dump_json(indent=2)


class SolverSettings(_Params):
    """Numerics of the MLS-MPM solver (not material properties)."""

    cfl: float = Field(
        0.35, gt=0.0, le=1.0,
        description="CFL number: dt = cfl * dx / (wave speed + pull speed)",
    )
    dt: float | None = Field(
        None, gt=0.0, le=0.01,
        description="fixed substep, s (None: from the CFL number)",
    )
    particles_per_cell: float = Field(
        4.0, ge=1.0, le=64.0,
        description="particles per grid cell (2D; 3D uses it to the power 3/2): sets dx",
    )
    hold_time: float = Field(
        0.1, ge=0.0, le=60.0,
        description="time simulated after the grippers stop, s",
    )
    max_substeps: int = Field(
        2_000_000, ge=1, description="a run needing more substeps is refused"
    )
    margin_cells: int = Field(
        4, ge=3, le=64, description="empty grid cells around the domain"
    )


class SimulationParams(_Params):
    """What ``--params P.json`` holds: ``{"material": {...}, "solver": {...}}``."""

    material: MaterialParams = MaterialParams()
    solver: SolverSettings = SolverSettings()

    @model_validator(mode="before")
    @classmethod
    def _flat_material(cls, data: Any) -> Any:
        # A flat object of material keys (what a material fit writes) is accepted too.
        if isinstance(data, dict) and data and not ({"material", "solver"} & set(data)):
            return {"material": data}
        return data


def _first_error(exc: ValidationError, what: str) -> ConfigError:
    first = exc.errors()[0]
    where = ".".join(str(x) for x in first["loc"])
    value = first.get("input")
    shown = "" if isinstance(value, dict) else f" (got {value!r})"
    return ConfigError(f"invalid {what} {where}: {first['msg']}{shown}")


def material_params(**values: Any) -> MaterialParams:
    """A validated :class:`MaterialParams`; bad values raise :class:`ConfigError`."""
    try:
        return MaterialParams(**values)
    except ValidationError as exc:
        raise _first_error(exc, "material parameter") from None


def parse_params(data: Any) -> SimulationParams:
    """Validate a parsed JSON object as :class:`SimulationParams`."""
    if isinstance(data, SimulationParams):
        return data
    if isinstance(data, MaterialParams):
        return SimulationParams(material=data)
    if not isinstance(data, dict):
        raise ConfigError("simulation parameters must be a JSON object")
    try:
        return SimulationParams.model_validate(data)
    except ValidationError as exc:
        raise _first_error(exc, "simulation parameter") from None


def load_params(path: str | Path) -> SimulationParams:
    """Read simulation parameters from a JSON file.

    The file holds ``{"material": {...}, "solver": {...}}`` (either part may be left
    out) or a flat object of :class:`MaterialParams` keys.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"parameter file not found: {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"parameter file {path} is not valid JSON: {exc}") from None
    return parse_params(data)
