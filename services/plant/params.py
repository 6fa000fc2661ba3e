"""X-Cell parameters: Table I of Eom & Jung (2005) where it has them, Gavrilets' X-Cell 60 table otherwise.

Sources (see docs/model.md §1):
  [EJ]  Eom & Jung, ICCAS 2005, Table I.
  [G]   V. Gavrilets, "Dynamic Model for a Miniature Aerobatic Helicopter", Handbook of UAVs ch. 15
        (MIT X-Cell 60 SE table).
  [ISA] standard sea-level air density.
"""
from __future__ import annotations

import math
import operator
from dataclasses import asdict, dataclass, fields


@dataclass(frozen=True)
class XCellParams:
    m: float = 7.7  # kg [EJ]
    Ixx: float = 0.18  # kg m^2 [EJ]
    Iyy: float = 0.35  # kg m^2 [EJ]
    Izz: float = 0.28  # kg m^2 [G]
    g: float = 9.81  # m/s^2
    rho: float = 1.225  # kg/m^3 [ISA]
    # main rotor
    R_mr: float = 0.75  # m [EJ]
    c_mr: float = 0.06  # m [EJ]
    h_mr: float = 0.235  # m, hub above c.g. [EJ]
    a_mr: float = 5.5  # 1/rad [EJ]
    gamma_fb: float = 1.05  # flybar Lock number [EJ]; used in the 16/gamma terms (docs/model.md §2)
    gamma_mr: float = 4.0  # blade Lock number [EJ]; fixes I_beta, hence S_beta
    omega_mr: float = 167.0  # rad/s [EJ]
    K_beta: float = 54.0  # N m/rad hub torsional stiffness [G]
    n_blades: int = 2  # [G]
    C_D0: float = 0.024  # blade profile drag [G]
    C_T_max: float = 0.0055  # [G]
    # fuselage drag areas
    S_x: float = 0.1  # m^2 [G]
    S_y: float = 0.22  # m^2 [G]
    S_z: float = 0.15  # m^2 [G]
    # tail rotor
    R_tr: float = 0.13  # m [G]
    c_tr: float = 0.029  # m [G]
    a_tr: float = 5.0  # 1/rad [G]
    gear_tr: float = 4.66  # tail/main rotor speed ratio [G]
    l_tr: float = 0.91  # m aft of c.g. [G]
    h_tr: float = 0.08  # m above c.g. [G]
    # vertical fin, horizontal stabiliser
    S_vf: float = 0.012  # m^2 [G]
    a_vf: float = 2.0  # 1/rad [G]
    S_ht: float = 0.01  # m^2 [G]
    a_ht: float = 3.0  # 1/rad [G]
    l_ht: float = 0.71  # m aft [G]
    # actuator limits (rad) [G]
    lat_max: float = 0.096
    lon_max: float = 0.096
    col_max: float = 0.183
    ped_max: float = 0.38

    def __post_init__(self):
        check_numbers(self, "plant parameter ", positive=True)

    # Derived quantities -------------------------------------------------------------------------------
    @property
    def disc_area(self) -> float:
        return math.pi * self.R_mr**2

    @property
    def tip_speed(self) -> float:
        return self.omega_mr * self.R_mr

    @property
    def solidity(self) -> float:
        return self.n_blades * self.c_mr / (math.pi * self.R_mr)

    @property
    def I_beta(self) -> float:
        """Blade flapping inertia implied by gamma_mr = rho a c R^4 / I_beta (docs/model.md §2: 0.032 kg m^2)."""
        return self.rho * self.a_mr * self.c_mr * self.R_mr**4 / self.gamma_mr

    @property
    def S_beta(self) -> float:
        """Stiffness number S_beta = 8 (lambda_beta^2 - 1)/gamma_mr, lambda_beta^2 - 1 = K_beta/(I_beta Omega^2)."""
        return 8.0 * self.K_beta / (self.I_beta * self.omega_mr**2) / self.gamma_mr

    @property
    def v_induced_hover(self) -> float:
        """Hover induced velocity sqrt(m g / (2 rho pi R^2)) (about 4.2 m/s)."""
        return math.sqrt(self.m * self.g / (2.0 * self.rho * self.disc_area))

    def replace(self, **changes) -> "XCellParams":
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"unknown plant parameter(s): {', '.join(sorted(unknown))}")
        return XCellParams(**{**asdict(self), **changes})


def check_numbers(config, prefix: str = "", positive: bool = False, nonnegative: bool = False,
                  skip: tuple = ()) -> None:
    """Every field of the dataclass `config` (but those in `skip`) a finite number, and > 0 (`positive`) or >= 0
    (`nonnegative`), in field order; the ValueError names the first that is not (after `prefix`)."""
    for f in fields(config):
        if f.name in skip:
            continue
        v = getattr(config, f.name)
        finite = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        if nonnegative and not (finite and v >= 0):
            raise ValueError(f"{prefix}{f.name} must be a finite number >= 0, got {v!r}")
        if not finite:
            raise ValueError(f"{prefix}{f.name} must be a finite number, got {v!r}")
        if positive and v <= 0:
            raise ValueError(f"{prefix}{f.name} must be positive, got {v!r}")


_LIMITS = {"<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge}


def check_limits(config, limits: dict[str, tuple[str, float, str]], prefix: str = "") -> None:
    """Each field named in `limits` within its bound, `name: (op, bound, unit)` with op one of <, <=, >, >= (the
    fields already numbers: check_numbers); the ValueError names the first that is not, its bound and unit."""
    for name, (op, bound, unit) in limits.items():
        v = getattr(config, name)
        if not _LIMITS[op](v, bound):
            raise ValueError(f"{prefix}{name} must be {op} {bound:g}{unit}, got {v!r}")
