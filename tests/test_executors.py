"""The studies on executors: threads, processes and a Dask ``LocalCluster`` give the serial table bit for bit.

The runs are short (0.6 s of ramps on the realistic rig, two seeds, the PI and a seeded example PGNN
spec); the Dask cluster has two worker processes of one thread each (what a cluster of machines
does: every task pickled, run in another interpreter, its result sent back). The CLI's
``--scheduler`` is checked on its error paths and once against that cluster.
"""

from __future__ import annotations

import concurrent.futures
import json
import multiprocessing
import sys
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from pgnn_casadi.cli import main
from pgnn_casadi.closed_loop import (
    MapParallelization,
    RandomForceRamps,
    SeedVariation,
    monte_carlo,
    ood_study,
    seed_study,
)
from pgnn_casadi.codegen import ExampleKind, example_spec
from pgnn_casadi.errors import ConfigurationError
from pgnn_casadi.plant import paper_parameters
from pgnn_casadi.sim import VirtualRig

SHORT = RandomForceRamps(duration=0.6, settle=0.2)
SEEDS = (1, 2)
OOD_RANGES = (("forces above", (5000.0, 6000.0)),)


@pytest.fixture(scope="module")
def rig() -> VirtualRig:
    return VirtualRig(paper_parameters())


@pytest.fixture(scope="module")
def ffs() -> dict:
    return {"PI": None, "PI + PGNN": example_spec(ExampleKind.PGNN)}


@pytest.fixture(scope="module")
def serial(rig, ffs):
    return seed_study(SHORT, ffs, rig, seeds=SEEDS)


@pytest.fixture(scope="module")
def cluster():
    """A Dask LocalCluster of two worker processes, one thread each (no dashboard: no fixed port)."""
    distributed = pytest.importorskip("distributed")
    t0 = time.perf_counter()
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
    ) as lc:
        print(f"LocalCluster up in {time.perf_counter() - t0:.1f} s")
        yield lc


def test_thread_pool_equals_serial(rig, ffs, serial) -> None:
    with concurrent.futures.ThreadPoolExecutor(2) as ex:
        st = seed_study(SHORT, ffs, rig, seeds=SEEDS, executor=ex)
        noise = seed_study(SHORT, ffs, rig, seeds=(3, 4), variation=SeedVariation.NOISE, executor=ex)
        o = ood_study(ffs, rig, speeds=(0.02,), force_ranges=OOD_RANGES, base=SHORT, seeds=SEEDS, executor=ex)
        mc = monte_carlo(ffs, rig, n=3, experiment=SHORT, executor=ex, members_per_task=2)
    assert np.array_equal(st.ise, serial.ise) and st.to_dict() == serial.to_dict()
    assert np.array_equal(noise.ise, seed_study(SHORT, ffs, rig, seeds=(3, 4), variation=SeedVariation.NOISE).ise)
    o0 = ood_study(ffs, rig, speeds=(0.02,), force_ranges=OOD_RANGES, base=SHORT, seeds=SEEDS)
    assert o.samples.shape == (2, 2, 2) and np.array_equal(o.samples, o0.samples)
    mc0 = monte_carlo(ffs, rig, n=3, experiment=SHORT)
    assert np.array_equal(mc.ise, mc0.ise) and mc.nominal_ise == mc0.nominal_ise


def test_process_pool_equals_serial(rig, ffs, serial) -> None:
    with concurrent.futures.ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as ex:
        st = seed_study(SHORT, ffs, rig, seeds=SEEDS, executor=ex)
    assert np.array_equal(st.ise, serial.ise)


def test_dask_local_cluster_equals_serial(rig, ffs, serial, cluster) -> None:
    """Acceptance check 5 of issue 17: a LocalCluster sweep equals the serial one bit for bit."""
    distributed = pytest.importorskip("distributed")
    with distributed.Client(cluster) as client:
        ex = client.get_executor()
        st = seed_study(SHORT, ffs, rig, seeds=SEEDS, executor=ex)
        mc = monte_carlo(ffs, rig, n=2, experiment=SHORT, executor=ex, members_per_task=1)
    assert np.array_equal(st.ise, serial.ise)
    mc0 = monte_carlo(ffs, rig, n=2, experiment=SHORT)
    assert np.array_equal(mc.ise, mc0.ise) and mc.nominal_ise == mc0.nominal_ise


def test_map_parallelization_is_casadi_s_and_a_string_is_refused(rig) -> None:
    x = ca.SX.sym("x")
    f = ca.Function("f", [x], [x**2])
    for m in MapParallelization:  # the values are the strings CasADi's map knows
        assert float(f.map(2, m.value, 2)(ca.DM([[1.0, 3.0]]))[1]) == 9.0
    exp = RandomForceRamps(duration=0.4, settle=0.2)
    ser = monte_carlo({"PI": None}, rig, n=2, experiment=exp, parallelization=MapParallelization.SERIAL)
    thr = monte_carlo({"PI": None}, rig, n=2, experiment=exp, parallelization=MapParallelization.THREAD)
    assert np.array_equal(ser.ise, thr.ise)
    with pytest.raises(ConfigurationError, match=r"MapParallelization\.THREAD"):
        monte_carlo({"PI": None}, rig, n=2, experiment=exp, parallelization="thread")
    with pytest.raises(ConfigurationError, match=r"concurrent\.futures\.Executor"):
        seed_study(exp, {"PI": None}, rig, seeds=(1,), executor=object())


# ----------------------------------------------------------------------------- CLI --scheduler
def _cli(tmp_path: Path, *extra: str) -> list[str]:
    return ["closed-loop", "force-ramps", "--rig", "ideal", "--duration", "0.6", "--out", str(tmp_path / "out"), *extra]


def test_cli_scheduler_without_dask_says_what_to_install(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    assert main(_cli(tmp_path, "--draws", "2", "--scheduler", "tcp://127.0.0.1:8786")) == 2
    err = capsys.readouterr().err
    assert "pgnn-casadi[dask]" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_cli_scheduler_needs_draws(tmp_path, capsys) -> None:
    assert main(_cli(tmp_path, "--scheduler", "tcp://127.0.0.1:8786")) == 2
    assert "give --draws N" in capsys.readouterr().err


def test_cli_scheduler_unreachable_is_a_clear_error(tmp_path, capsys) -> None:
    pytest.importorskip("distributed")
    t0 = time.perf_counter()
    assert main(_cli(tmp_path, "--draws", "2", "--scheduler", "tcp://127.0.0.1:9")) == 2  # nothing listens there
    assert time.perf_counter() - t0 < 20
    err = capsys.readouterr().err
    assert "no Dask scheduler answered" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()
    assert main(_cli(tmp_path, "--draws", "2", "--scheduler", "no-port")) == 2
    assert "tcp://HOST:PORT" in capsys.readouterr().err


def test_cli_scheduler_on_local_cluster_equals_the_serial_draws(tmp_path, cluster, capsys) -> None:
    assert main(_cli(tmp_path / "a", "--draws", "2")) == 0
    assert main(_cli(tmp_path / "b", "--draws", "2", "--scheduler", cluster.scheduler_address)) == 0
    a, b = (json.loads((tmp_path / d / "out" / "draws.json").read_text()) for d in ("a", "b"))
    assert a == b and a["seeds"] == [11, 12]
