"""Shared fixtures of the foundation tests: parameter sets and cached configurations/simulators.

Building a configuration's CasADi Functions and a Simulator's sample step takes a fraction of a
second each; they are built once per test session here and reused (the model parameter vector is an
input of every Function, so tests vary parameters through ``p`` instead of rebuilding).
"""

from __future__ import annotations

import numpy as np
import pytest

from pgnn_casadi.plant import (
    BAR,
    LPM,
    FreeCylinder,
    ParameterSet,
    PrescribedMotion,
    Process,
    Rig,
    ValveCharacteristic,
    paper_parameters,
)
from pgnn_casadi.sim import Simulator

#: The longest test modules, longest first (measured: ``pytest --durations=0``, summed per file): they
#: start first, one per worker, and the short ones fill in behind them. ``--dist loadfile`` runs a
#: module on one worker, so a long one started last is the suite's tail (the quick reproduction,
#: over ten minutes, had been scheduled last: xdist orders modules by their number of tests unless
#: ``--no-loadscope-reorder``). Only the order changes, never what runs.
LONGEST_FIRST = (
    "tests/test_reproduce.py",
    "tests/test_output_safety.py",
    "tests/test_certified_training.py",
    "tests/test_notebooks.py",
    "tests/test_codegen_plc_tools.py",
    "tests/test_closed_loop.py",
    "tests/test_identify_foreign.py",
    "tests/test_codegen_export.py",
    "tests/test_identify.py",
    "tests/test_simulate.py",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Put the modules of :data:`LONGEST_FIRST` first, in its order (a stable sort: the rest keep theirs)."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::", 1)[0], len(rank)))


#: Orifice valve used where the tests need a fully analytic valve law: 40 L/min per edge at 100 %
#: opening and 35 bar drop (a typical proportional valve size; about 3.6 L/min at 14 %, 20 bar).
ORIFICE_Q_NOM = 40.0 * LPM
ORIFICE_DP_NOM = 35.0 * BAR


@pytest.fixture(scope="session")
def paper() -> ParameterSet:
    """The built-in paper set (Tables 1-3, shipped valve table)."""
    return paper_parameters()


@pytest.fixture(scope="session")
def orifice_valve() -> ValveCharacteristic:
    """The analytic orifice valve ``Q = Q_nom u/100 sqrt(dp/dp_nom)`` per edge."""
    return ValveCharacteristic.orifice(Q_nom=ORIFICE_Q_NOM, dp_nom=ORIFICE_DP_NOM)


@pytest.fixture(scope="session")
def orifice_params(paper: ParameterSet, orifice_valve: ValveCharacteristic) -> ParameterSet:
    """The paper set with the orifice valve instead of the table."""
    return paper.replace(valve=orifice_valve, name="paper-orifice")


@pytest.fixture(scope="session")
def free_paper(paper: ParameterSet) -> FreeCylinder:
    return FreeCylinder(paper)


@pytest.fixture(scope="session")
def free_orifice(orifice_params: ParameterSet) -> FreeCylinder:
    return FreeCylinder(orifice_params)


@pytest.fixture(scope="session")
def rig_orifice(orifice_params: ParameterSet) -> Rig:
    return Rig(orifice_params)


@pytest.fixture(scope="session")
def process_orifice(orifice_params: ParameterSet) -> Process:
    return Process(orifice_params)


@pytest.fixture(scope="session")
def prescribed_paper(paper: ParameterSet) -> PrescribedMotion:
    return PrescribedMotion(paper)


@pytest.fixture(scope="session")
def prescribed_orifice(orifice_params: ParameterSet) -> PrescribedMotion:
    return PrescribedMotion(orifice_params)


@pytest.fixture(scope="session")
def free_sim(free_paper: FreeCylinder) -> Simulator:
    """Free cylinder, paper set, DEFAULT SimulationSettings (1 kHz, 0.125 ms RK4, no JIT)."""
    return Simulator(free_paper)


@pytest.fixture(scope="session")
def prescribed_sim(prescribed_paper: PrescribedMotion) -> Simulator:
    """Prescribed motion, paper set, default settings."""
    return Simulator(prescribed_paper)


@pytest.fixture(scope="session")
def prescribed_orifice_sim(prescribed_orifice: PrescribedMotion) -> Simulator:
    """Prescribed motion with the orifice valve (exactly closed at u = 0), default settings."""
    return Simulator(prescribed_orifice)


@pytest.fixture()
def rng() -> np.random.Generator:
    """A freshly seeded generator per test (tests are independent of their order)."""
    return np.random.default_rng(20240611)
