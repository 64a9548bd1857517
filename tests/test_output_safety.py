"""Output directories under real processes: concurrent runs, SIGKILL at random moments, symlinks, modes.

Every command that writes a directory goes through :class:`pgnn_casadi.files.OutputDir`. These tests
run the real command line (``python -m pgnn_casadi``) in subprocesses:

* two runs into one ``--out``: exactly one writes; the other exits non-zero naming the first;
* ``--force`` reruns killed with SIGKILL at random moments (seeded): ``--out`` is afterwards always
  either the complete old result or the complete new one, and the next run leaves no leftovers;
* a symlinked ``--out`` is followed (the result lands in the target), never a traceback;
* under umask 022 every file is world-readable and every directory 0755;
* no CasADi JIT temporaries land in the working directory.

The number of kills per command is 5 in the suite (``PGNN_SAFETY_KILLS`` overrides it; the acceptance
run of issue 12 used ``PGNN_SAFETY_KILLS=20``, which costs about four minutes more on two cores);
``reproduce --quick`` lives in ``test_reproduce.py`` beside the run it compares with.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow

KILLS = int(os.environ.get("PGNN_SAFETY_KILLS", "5"))


# ----------------------------------------------------------------------------- helpers
def start(args: Sequence[str], cwd: Path) -> subprocess.Popen:
    """``pgnn-fit ARGS`` as a subprocess under umask 022 (its own process group, for a clean kill)."""
    return subprocess.Popen(
        [sys.executable, "-m", "pgnn_casadi", *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: (os.umask(0o022), os.setpgrp()),
    )


def run(args: Sequence[str], cwd: Path, *, timeout: float = 600) -> subprocess.CompletedProcess:
    p = start(args, cwd)
    out, err = p.communicate(timeout=timeout)
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def listing(directory: Path) -> dict[str, int]:
    """Relative path -> size of every file under ``directory``."""
    return {str(p.relative_to(directory)): p.stat().st_size for p in sorted(directory.rglob("*")) if p.is_file()}


def leftovers(out: Path) -> list[str]:
    return sorted(p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.pgnn-"))


def assert_no_traceback(proc: subprocess.CompletedProcess) -> None:
    assert "Traceback" not in proc.stderr, proc.stderr


def kill_at_random_moments(
    args: Sequence[str],
    cwd: Path,
    out: Path,
    *,
    duration: float,
    is_old: Callable[[Path], bool],
    is_new: Callable[[Path], bool],
    kills: int = KILLS,
    seed: int = 0,
) -> dict[str, int]:
    """Kill ``--force`` reruns at ``kills`` uniform random moments in [0, 1.1 duration]; check ``out`` each time."""
    rng = np.random.default_rng(seed)
    seen = {"old": 0, "new": 0}
    for k, t_kill in enumerate(rng.uniform(0.0, 1.1 * duration, kills)):
        p = start(args, cwd)
        time.sleep(t_kill)
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        old, new = is_old(out), is_new(out)
        assert old or new, f"kill {k} at {t_kill:.2f} s: {out} is neither the old nor the new result: {listing(out)}"
        seen["old" if old else "new"] += 1
    return seen


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A campaign, a data set and a model, made once (in a directory that is also the cwd of every run)."""
    from pgnn_casadi.identify import PAPER_RIG_CAMPAIGN, make_identification_campaign

    d = tmp_path_factory.mktemp("safety")
    # the paper-rig campaign (ideal preset, as committed): the tests are about the output, not the fit, and
    # a fit that does not converge exits 1
    make_identification_campaign(d / "camp", quick=True, seed=3, rig=PAPER_RIG_CAMPAIGN)
    # nor about the valve table check, which refits with a second model and doubles every run
    steps = d / "camp" / "job_steps.toml"
    steps.write_text(steps.read_text().replace("[solver]\n", "[solver]\ntable_check = false\n"))
    assert run(["dataset", "pgnn", "--out", "data.csv"], d).returncode == 0
    assert run(["train", "physical", "--data", "data.csv", "--out", "model", "--no-progress"], d).returncode == 0
    return d


def _identify(out: str, *extra: str) -> list[str]:
    return ["identify", "camp/job_steps.toml", "--out", out, "--quiet", *extra]


IDENTIFY_FILES = {"params.json", "params.toml", "params_valve.csv", "report.md"}


def _fit_iterations(out: Path) -> int | None:
    """The iterations of a complete identify output (None: incomplete)."""
    files = {p.name for p in out.iterdir()} if out.is_dir() else set()
    if not IDENTIFY_FILES <= files or not any(f.endswith(".png") for f in files):
        return None
    return json.loads((out / "params.json").read_text())["iterations"]


# ----------------------------------------------------------------------------- concurrency
@pytest.mark.parametrize(
    "command",
    [
        _identify("out"),
        ["train", "physical", "--data", "data.csv", "--out", "out", "--no-progress"],
        ["export", "model", "--format", "st", "--out", "out"],
    ],
    ids=["identify", "train", "export"],
)
def test_two_runs_into_one_out_one_writes(work: Path, command: list[str]) -> None:
    out = work / "out"
    if out.exists():
        import shutil

        shutil.rmtree(out)
    first = start(command, work)
    lock = work / ".out.pgnn-lock"
    t0 = time.monotonic()
    while not lock.exists() and first.poll() is None and time.monotonic() - t0 < 60:
        time.sleep(0.01)
    second = run(command, work)
    o1, e1 = first.communicate(timeout=600)
    codes = sorted([first.returncode, second.returncode])
    assert codes[0] == 0 and codes[1] != 0, (first.returncode, e1, second.returncode, second.stderr)
    loser = second if second.returncode else subprocess.CompletedProcess(first.args, first.returncode, o1, e1)
    assert "another run is writing it" in loser.stderr or "exists and is not empty" in loser.stderr, loser.stderr
    if lock.exists() or first.returncode == 0:  # the overlap case: the second run named the first
        assert "pid" in loser.stderr or "exists" in loser.stderr
    assert_no_traceback(second)
    assert leftovers(out) == [] and out.is_dir()


# ----------------------------------------------------------------------------- kills
def test_identify_killed_at_random_moments(work: Path) -> None:
    out = work / "fit_k"
    assert run(_identify("fit_k", "--max-iter", "3"), work).returncode in (0, 1)  # the old result
    t0 = time.monotonic()
    new_args = _identify("fit_k", "--force")
    assert run(new_args, work).returncode in (0, 1)
    duration = time.monotonic() - t0
    new_iter = _fit_iterations(out)
    assert new_iter is not None and new_iter > 3
    assert run(_identify("fit_k", "--max-iter", "3", "--force"), work).returncode in (0, 1)
    old_iter = _fit_iterations(out)
    assert old_iter is not None and old_iter <= 3
    seen = kill_at_random_moments(
        new_args,
        work,
        out,
        duration=duration,
        is_old=lambda o: _fit_iterations(o) == old_iter,
        is_new=lambda o: _fit_iterations(o) == new_iter,
    )
    assert seen["old"] + seen["new"] == KILLS
    final = run(new_args, work)
    assert final.returncode in (0, 1) and _fit_iterations(out) == new_iter
    assert leftovers(out) == []


MODEL_FILES = {"artefact.json", "feedforward.json", "weights.npz", "metrics.json", "history.json", "ff_step.casadi"}


def _model_seed(out: Path) -> int | None:
    files = {p.name for p in out.iterdir()} if out.is_dir() else set()
    if not MODEL_FILES | {"ff_update.casadi", "loss.png"} <= files:
        return None
    return json.loads((out / "artefact.json").read_text())["settings"].get("seed")


def test_train_killed_at_random_moments(work: Path) -> None:
    out = work / "nn_k"

    def args(seed: int) -> list[str]:
        return ["train", "nn", "--data", "data.csv", "--out", "nn_k", "--epochs", "2", "--seed", str(seed),
                "--no-progress", "--force"]  # fmt: skip

    assert run(args(1), work).returncode == 0
    t0 = time.monotonic()
    assert run(args(2), work).returncode == 0
    duration = time.monotonic() - t0
    assert _model_seed(out) == 2 and (out / "loss.png").is_file()
    assert run(args(1), work).returncode == 0
    seen = kill_at_random_moments(
        args(2),
        work,
        out,
        duration=duration,
        is_old=lambda o: _model_seed(o) == 1,
        is_new=lambda o: _model_seed(o) == 2,
    )
    assert seen["old"] + seen["new"] == KILLS
    assert run(args(2), work).returncode == 0 and _model_seed(out) == 2
    assert leftovers(out) == []


def _vectors(out: Path) -> int | None:
    files = {p.name for p in out.iterdir()} if out.is_dir() else set()
    if "manifest.json" not in files or not any(f.endswith(".st") for f in files):
        return None
    m = json.loads((out / "manifest.json").read_text())
    if not all((out / f["path"]).is_file() for f in m["files"]):
        return None
    return len(m["test_vectors"]["step"]["rows"])


def test_export_killed_at_random_moments(work: Path) -> None:
    out = work / "plc_k"

    def args(n: int) -> list[str]:
        return ["export", "model", "--format", "st,c", "--out", "plc_k", "--vectors", str(n), "--force", "--verify"]

    assert run(args(200), work).returncode == 0
    n_old = _vectors(out)
    t0 = time.monotonic()
    assert run(args(300), work).returncode == 0
    duration = time.monotonic() - t0
    n_new = _vectors(out)
    assert None not in (n_old, n_new) and n_new != n_old, (n_old, n_new)
    assert run(args(200), work).returncode == 0 and _vectors(out) == n_old
    seen = kill_at_random_moments(
        args(300), work, out, duration=duration, is_old=lambda o: _vectors(o) == n_old,
        is_new=lambda o: _vectors(o) == n_new,
    )  # fmt: skip
    assert seen["old"] + seen["new"] == KILLS
    assert run(args(300), work).returncode == 0 and _vectors(out) == n_new
    assert leftovers(out) == []


# ----------------------------------------------------------------------------- symlinks, modes, cwd
def test_symlinked_out_is_followed_and_files_are_world_readable(work: Path) -> None:
    target = work / "real_fit"
    link = work / "fit_link"
    target.mkdir()
    link.symlink_to(target)
    proc = run(_identify("fit_link", "--force"), work)
    assert_no_traceback(proc)
    assert proc.returncode in (0, 1), proc.stderr
    assert link.is_symlink() and (target / "params.json").is_file()
    dangling = work / "dangling"
    dangling.symlink_to(work / "not_yet")
    proc = run(["export", "model", "--format", "st", "--out", "dangling"], work)
    assert_no_traceback(proc)
    assert proc.returncode == 0 and (work / "not_yet" / "manifest.json").is_file() and dangling.is_symlink()
    for d in (target, work / "not_yet", work / "model"):
        assert d.stat().st_mode & 0o777 == 0o755, (d, oct(d.stat().st_mode))
        for f in d.rglob("*"):
            mode = f.stat().st_mode & 0o777
            assert mode == (0o755 if f.is_dir() else 0o644), (f, oct(mode))


def test_no_jit_temporaries_in_the_working_directory(work: Path) -> None:
    strays = [p.name for p in work.iterdir() if p.name.startswith(("jit_tmp", "tmp_casadi_compiler_shell"))]
    assert strays == []


def test_interrupt_prints_no_traceback(work: Path) -> None:
    # from the end of start-up on: before pgnn-fit's code runs, Python's own start-up (site, the
    # editable finder) and the import of the command line print their traceback themselves; that
    # window (about 50 ms idle) grows with the machine's load, so it is measured here, in this run
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-c", "import pgnn_casadi.cli"], cwd=work, check=True)
    startup = time.monotonic() - t0
    for delay in (startup + 0.05, startup + 0.3, startup + 1.5):
        p = start(_identify("fit_int", "--force"), work)
        time.sleep(delay)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
        if p.returncode == 130:
            assert "pgnn-fit: interrupted" in err
        assert "Traceback" not in err, err
        assert leftovers(work / "fit_int") == []
