"""The entrance device of the piercing mill (Sec. 2.3, Fig. 7): two cylinders, two grippers, one billet.

Both cylinders are the full model of Eqs. 1-9 (each with its own valve, spool and chambers; the same
parameter set), mounted side by side and pushing in the same direction ``+x``. Each has a gripper;
a closed gripper couples its piston to the billet. The billet is the material of Eqs. 11-13
(:func:`~pgnn_casadi.plant.material_force`: ``F_yield``, ``tau_ext`` of the parameter set) with a
mass of its own.

Coupling (documented choice, not in the paper):

* a gripper is closed while its command ``g1`` / ``g2`` exceeds 0.5 (the sequencer sends 0 or 1);
* the billet and the gripped pistons move as one body of mass ``m_billet + sum m``:
  ``(m_billet + sum_i m) a_b = F_p - F_ext`` with the pushing force
  ``F_p = sum_i (F_act,i - F_int,i)`` over the gripped cylinders (Eq. 9 friction at the piston's
  speed while the billet moves, static friction up to break-away at rest, as in the ``process``
  configuration); the billet does not move backwards (the mill's rolls hold it);
* a gripped piston follows the billet with its acceleration plus a pull
  ``(v_b - v_i) / tau_grip`` towards the billet's speed (the gripper's compliance), so a small
  speed mismatch at the moment of gripping decays in a few ``tau_grip`` (default 5 ms);
* an open gripper leaves its cylinder free (the ``free`` configuration: friction, end stops).

States ``x, v, pA, pB`` (cylinder 1), ``x2, v2, pA2, pB2`` (cylinder 2), ``xb, vb`` (billet),
``F_lag`` (Eq. 13), then the spool states of both valves and the supply pressure when modelled.
Inputs ``u, u2`` (valve commands, %) and ``g1, g2`` (gripper commands, 0 or 1).

The parameter file of the mill is a parameter file of the cylinder (``docs/formats/parameter-file.md``)
with one more section ``[mill]``; the built-in ``mill`` preset is Tables 1-3's cylinder::

    base = "paper"
    F_yield = "1500 N"        # the billet's yield threshold (Eq. 11)
    [mill]
    m_billet = "140 kg"       # the billet's share of the moving mass
    tau_grip = "5 ms"         # compliance of a closed gripper

Examples
--------
>>> mp = load_mill("mill")
>>> mp.m_billet, mp.cylinder.F_yield
(140.0, 1500.0)
>>> cfg = MillEntrance(mp)
>>> cfg.input_names
('u', 'u2', 'g1', 'g2')
>>> round(mp.push_speed(5000.0) * 1e3, 1)  # steady billet speed at 5 kN pushing, mm/s
40.3
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from ..errors import InputFileError, ParameterError
from ..files import read_user_text
from ._configs import ConfigKind, Configuration, SpoolDynamics
from ._model import (
    ModelOptions,
    Supply,
    ValveEffects,
    actuator_force,
    chamber_pressure_rates,
    end_stop_force,
    friction,
    material_force,
    stribeck,
    unpack,
)
from ._params import ParameterSet, _from_mapping
from ._units import parse_quantity

__all__ = ["MILL_NAMES", "MillEntrance", "MillParameters", "load_mill"]

_BUILTIN_MILL = {"mill": Path(__file__).with_name("data") / "mill.toml"}

#: Names of the ``[mill]`` section: name -> (physical kind, meaning).
MILL_NAMES: dict[str, tuple[str, str]] = {
    "m_billet": ("mass", "the billet's share of the moving mass (kg)"),
    "tau_grip": ("time", "compliance of a closed gripper: time constant of the pull to the billet's speed (s)"),
}


@dataclasses.dataclass(frozen=True)
class MillParameters:
    """The entrance device: both cylinders' parameter set, the billet's mass, the grippers.

    Attributes
    ----------
    cylinder
        Parameter set of each of the two (identical) cylinders; its ``F_yield`` and ``tau_ext`` are the
        billet's material (Eqs. 11-13).
    m_billet
        The billet's share of the moving mass (kg).
    tau_grip
        Time constant (s) with which a closed gripper pulls its piston to the billet's speed.
    name, source
        Preset name or file stem; the file it came from.
    """

    cylinder: ParameterSet
    m_billet: float = 140.0
    tau_grip: float = 0.005
    name: str = ""
    source: str = ""

    def __post_init__(self) -> None:
        for n in ("m_billet", "tau_grip"):
            v = getattr(self, n)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ParameterError(f"[mill] {n} = {v!r}: give a positive value ({MILL_NAMES[n][1]})")
            object.__setattr__(self, n, float(v))

    def push_speed(self, F_push: float, *, gripped: int = 1) -> float:
        """Steady billet speed (m/s) under a constant resultant actuator force ``F_push`` (N), from rest.

        From Eqs. 11-13: ``m_tot dv/dt = tau_ext dF_lag/dt`` while the billet moves, so from rest
        ``v = tau_ext (F_p - F_yield) / m_tot`` with ``F_p = F_push - gripped F_int(v)`` (solved by
        fixed-point iteration); 0 below break-away.
        """
        c = self.cylinder
        m_tot = self.m_billet + gripped * c.m
        v = 0.0
        for _ in range(200):
            F_int = c.sigma * v + c.F_c0 + c.F_s0 * math.exp(-v / c.c_s) if v > 0 else c.F_c0 + c.F_s0
            v_new = max(c.tau_ext * (F_push - gripped * F_int - c.F_yield) / m_tot, 0.0)
            if abs(v_new - v) < 1e-12:
                break
            v = v_new
        return v

    def describe(self) -> str:
        """One line for reports."""
        c = self.cylinder
        return (
            f"mill {self.name or self.source or 'custom'}: two cylinders of set {c.name or c.source}, billet "
            f"{self.m_billet:g} kg, F_yield {c.F_yield:g} N, tau_ext {c.tau_ext * 1e3:g} ms, gripper "
            f"tau {self.tau_grip * 1e3:g} ms"
        )


def load_mill(source: str | os.PathLike[str] = "mill") -> MillParameters:
    """Load the mill's parameters: the built-in ``"mill"`` or a TOML file (module docstring).

    Raises
    ------
    InputFileError
        If the file does not exist or is not valid TOML.
    ParameterError
        If a name of ``[mill]`` is unknown or a value impossible (or one of the cylinder's, see
        :func:`~pgnn_casadi.plant.load_parameters`).
    UnitError
        If a value has no unit, an unknown unit or the wrong dimension.

    Examples
    --------
    >>> load_mill("mill").tau_grip
    0.005
    """
    key = str(source)
    if key in _BUILTIN_MILL:
        path, name = _BUILTIN_MILL[key], key
    else:
        path = Path(source)
        name = path.stem
        if not path.is_file():
            raise InputFileError(
                f"mill parameter file {path}: not found; give a TOML file path or the built-in set "
                f"{', '.join(_BUILTIN_MILL)}"
            )
    try:
        data: dict[str, Any] = tomllib.loads(read_user_text(path, "mill parameter file"))
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(f"mill parameter file {path}: not valid TOML ({exc})") from None
    section = data.pop("mill", None)
    if not isinstance(section, dict):
        raise ParameterError(
            f"mill parameter file {path}: no [mill] section; add one with "
            f"{', '.join(f'{k} ({v[1]})' for k, v in MILL_NAMES.items())}"
        )
    unknown = [k for k in section if k not in MILL_NAMES]
    if unknown:
        raise ParameterError(
            f"mill parameter file {path}: unknown name(s) {', '.join(map(repr, unknown))} in [mill]; valid: "
            f"{', '.join(MILL_NAMES)}"
        )
    values = {k: parse_quantity(v, MILL_NAMES[k][0], name=k, source=str(path)) for k, v in section.items()}
    cylinder = _from_mapping(data, path=path, name=name, chain=(str(path.resolve()),))
    return MillParameters(cylinder, **values, name=name, source=str(path))


class MillEntrance(Configuration):
    """The entrance device as a plant configuration (see the module docstring).

    Parameters
    ----------
    mill
        The mill's parameters (both cylinders, billet, grippers).
    options, spool, valve_effects, supply
        As for every configuration; both valves get the same spool and effects and draw from one
        supply.
    """

    kind = ConfigKind.MILL
    input_names = ("u", "u2", "g1", "g2")

    def __init__(
        self,
        mill: MillParameters,
        *,
        options: ModelOptions | None = None,
        spool: SpoolDynamics | None = None,
        valve_effects: ValveEffects | None = None,
        supply: Supply | None = None,
    ) -> None:
        super().__init__(mill.cylinder, options=options, spool=spool, valve_effects=valve_effects, supply=supply)
        self.mill = mill
        self.state_names = (
            ("x", "v", "pA", "pB", "x2", "v2", "pA2", "pB2", "xb", "vb", "F_lag")
            + self._spool_names()
            + self._spool_names("2")
            + self._supply_names()
        )
        self.output_names = (
            ("x", "v", "pA", "pB", "u", "F", "x2", "v2", "pA2", "pB2", "u2", "F2")
            + ("xb", "vb", "F_ext", "F_p", "g1", "g2")
            + (("u_spool", "u_spool2") if spool else ())
            + self._supply_names()
        )

    def _equations(self, x: ca.SX, w: ca.SX, p: ca.SX) -> tuple[ca.SX, ca.SX]:
        q0 = unpack(p)
        opts = self.options
        ns = 0 if self.spool is None else self.spool.n_states
        s1, s2 = x[11 : 11 + ns], x[11 + ns : 11 + 2 * ns]
        xs = x[11 + 2 * ns :]
        q = self._with_supply(q0, xs)
        xb, vb, lag = x[8], x[9], x[10]
        ds1, u1 = self._valve_opening(s1, w[0])
        ds2, u2 = self._valve_opening(s2, w[1])
        cyl = []
        for j, (pos, vel, pA, pB, u) in enumerate(((x[0], x[1], x[2], x[3], u1), (x[4], x[5], x[6], x[7], u2))):
            dpA, dpB, QA, QB = chamber_pressure_rates(pos, vel, pA, pB, u, q, self.valve, opts, self.valve_effects)
            F_act = actuator_force(pA, pB, q)
            F_stop = end_stop_force(pos, vel, self.half_stroke, opts)
            gripped = ca.if_else(w[2 + j] > 0.5, 1.0, 0.0)
            cyl.append((pos, vel, dpA, dpB, QA, QB, u, F_act, F_stop, gripped))
        F_break = q.F_c0 + q.F_s0
        F_p = 0.0
        m_tot = self.mill.m_billet
        for _, vel, _, _, _, _, _, F_act, F_stop, g in cyl:
            # moving billet: Eq. 9 at the piston's speed; at rest: static friction takes the load first
            F_int = ca.if_else(vb > opts.v_stick, stribeck(vel, q), ca.fmin(ca.fmax(F_act, -F_break), F_break))
            F_p = F_p + g * (F_act - F_int + F_stop)
            m_tot = m_tot + g * q.m
        F_ext, dlag = material_force(F_p, lag, q)
        a_free = (F_p - F_ext) / m_tot
        a_b = ca.if_else(ca.logic_and(vb <= 0, a_free < 0), -vb / opts.tau_stick, a_free)
        rates = []
        for _pos, vel, dpA, dpB, _, _, _, F_act, F_stop, g in cyl:
            F_applied = F_act + F_stop
            dv_free = (F_applied - friction(vel, F_applied, q.m, q, opts)) / q.m
            dv = ca.if_else(g > 0.5, a_b + (vb - vel) / self.mill.tau_grip, dv_free)
            rates.append(ca.vertcat(vel, dv, dpA, dpB))
        dpS = self._supply_rate(q0, xs, [(c[6], c[4], c[5]) for c in cyl])
        xdot = ca.vertcat(rates[0], rates[1], vb, a_b, dlag, ds1, ds2, dpS)
        c1, c2 = cyl
        y = ca.vertcat(
            x[0], x[1], x[2], x[3], w[0], c1[7], x[4], x[5], x[6], x[7], w[1], c2[7], xb, vb, F_ext, F_p, w[2], w[3]
        )
        if self.spool is not None:
            y = ca.vertcat(y, u1, u2)
        return xdot, ca.vertcat(y, xs)

    def default_state(self) -> np.ndarray:
        pA, pB = self._rest_pressures()
        x0 = np.array([0.0, 0.0, pA, pB, 0.0, 0.0, pA, pB, 0.0, 0.0, 0.0] + [0.0] * (self.nx - 11))
        if self.supply is not None:
            x0[-1] = self.params.p_S
        return x0
