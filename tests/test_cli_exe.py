"""The installed ``candidefit`` executable, run in subprocesses: usage errors are one stderr line
``candidefit: error: ...`` and exit status 2 (never a traceback), ``--help`` exits 0,
``subsets`` and ``bench`` give their JSON, and ``evaluate`` checks ``-o`` before the run, caps
``--jobs`` and stops on Ctrl-C with status 130."""

from __future__ import annotations

import fcntl
import json
import math
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

EXE = Path(sys.executable).with_name("candidefit")


def _has_entry_point() -> bool:
    """The package is installed in this interpreter's environment with its ``candidefit`` script."""
    from importlib.metadata import entry_points

    return any(ep.name == "candidefit" for ep in entry_points(group="console_scripts"))


# only a plain source tree (no install at all) skips; an install without its script fails below
pytestmark = pytest.mark.skipif(not _has_entry_point(), reason="candidefit is not installed in this environment")


def test_the_executable_is_installed_and_runs_this_checkout():
    """The script beside the interpreter exists and imports the package these tests import: this
    source tree (an editable install), or a copy of it file for file (``pip install .``, as CI's
    core-only environment is installed)."""
    import candidefit

    assert EXE.is_file() and os.access(EXE, os.X_OK), EXE
    shebang = EXE.read_text().splitlines()[0]
    assert shebang.startswith("#!") and Path(shebang[2:].strip()).parent == EXE.parent, shebang
    where = subprocess.run([shebang[2:].strip(), "-c", "import candidefit; print(candidefit.__file__)"],
                           capture_output=True, text=True, timeout=60)
    package = Path(candidefit.__file__).resolve().parent
    assert Path(where.stdout.strip()).resolve() == package / "__init__.py"
    source = Path(__file__).resolve().parents[1] / "src" / "candidefit"
    if package != source:  # installed as a copy: the same modules, byte for byte
        mine = {p.relative_to(source): p.read_bytes() for p in source.rglob("*.py")}
        installed = {p.relative_to(package): p.read_bytes() for p in package.rglob("*.py")}
        assert installed == mine


def run(*args, timeout: float = 120, cwd=None) -> subprocess.CompletedProcess:
    """Run the executable; PYTHONWARNINGS unset so that the program's own filter is what counts."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONWARNINGS", "CANDIDEFIT_MODEL")}
    return subprocess.run([str(EXE), *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          cwd=cwd, env=env)


def assert_one_error_line(res: subprocess.CompletedProcess, status: int = 2) -> str:
    assert "Traceback" not in res.stderr + res.stdout, res.stderr
    lines = res.stderr.splitlines()
    assert len(lines) == 1 and res.stderr.endswith("\n"), res.stderr
    assert lines[0].startswith("candidefit: error: "), lines[0]
    assert res.returncode == status, (res.returncode, res.stderr)
    return lines[0]


@pytest.fixture(scope="module")
def junk(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("junk")
    (d / "folder").mkdir()
    return d


USAGE_ERRORS = {
    "unknown option": (["fit", "--bogus"], "No such option: --bogus"),
    "not a number": (["fit", "--lambda", "abc"], "--lambda must be a number, got abc"),
    "one of two values": (["fit", "--image-size", "100"], "--image-size"),
    "unknown command": (["bogus"], "No such command 'bogus'"),
    "missing file": (["model", "install", "{junk}/missing.wfm"], "does not exist"),
    "missing landmark file": (["fit", "--landmarks", "{junk}/missing.pts", "--image-size", "100", "100"],
                              "{junk}/missing.pts: landmark file not found"),
    "lambda-c not a number": (["fit", "--lambda-c", "abc"], "--lambda-c must be a number, got abc"),
    "lambda-c out of range (subsets)": (["subsets", "--lambda-c", "2"], "--lambda-c must be in (0, 1], got 2.0"),
    "lambda-c out of range (fit)": (["fit", "--landmarks", "{shared}/images/einstein.pts", "--image-size", "817",
                                     "1024", "--lambda-c", "0"], "--lambda-c"),
    "directory for a file": (["model", "install", "{junk}/folder"], "is a directory"),
    "negative seed (evaluate)": (["evaluate", "synthetic", "--seed", "-1"], "--seed must be 0 or more, got -1"),
    "negative seed (bench)": (["bench", "--seed", "-1"], "--seed must be 0 or more, got -1"),
    "zero jobs": (["evaluate", "synthetic", "--jobs", "0"], "--jobs must be 1 or more, got 0"),
    "zero trials": (["evaluate", "synthetic", "--trials", "0"], "--trials must be 1 or more, got 0"),
}


@pytest.mark.parametrize("case", list(USAGE_ERRORS))
def test_usage_error_is_one_line_and_status_2(case, junk, shared_dir):
    args, expected = USAGE_ERRORS[case]
    res = run(*[a.format(junk=junk, shared=shared_dir) for a in args])
    line = assert_one_error_line(res)
    assert expected.format(junk=junk) in line
    if "lambda-c" in case:  # the library's parameter name became the flag
        assert "lambda_c" not in line
    assert res.stdout == ""


@pytest.mark.parametrize("args", [[], ["model"]])
def test_no_command_prints_help_on_stdout_and_one_error_line(args):
    res = run(*args)
    line = assert_one_error_line(res)
    assert "missing command" in line
    assert "Usage:" in res.stdout and ("evaluate" in res.stdout or "install" in res.stdout)


@pytest.mark.parametrize("args", [["--help"], ["fit", "--help"], ["model", "install", "--help"]])
def test_help_exits_0(args):
    res = run(*args)
    assert res.returncode == 0 and res.stderr == "" and "Usage:" in res.stdout


def test_subsets_json_counts(model, model_path):
    """ibug68: 52 estimable action units and 13 shape units, as the library's own
    split_parameters gives them, subsets U_k and all."""
    from candidefit.fit.schemes import get_scheme
    from candidefit.fit.subsets import LAMBDA_C_DEFAULT, split_parameters

    res = run("subsets", "--json", "--model", model_path)
    assert res.returncode == 0 and res.stderr == ""
    d = json.loads(res.stdout)
    assert d["estimable_animation_units"] == 52 and d["estimable_shape_units"] == 13
    assert d["landmarks"] == "ibug68" and d["lambda_c"] == LAMBDA_C_DEFAULT
    scheme = get_scheme("ibug68", model)
    a = split_parameters(model.A, scheme.vertex_indices, model.animation_unit_names, LAMBDA_C_DEFAULT)
    s = split_parameters(model.S, scheme.vertex_indices, model.shape_unit_names, LAMBDA_C_DEFAULT)
    assert (len(a.estimable), len(s.estimable)) == (52, 13)
    assert d["feature_points"] == len(scheme.vertex_indices)
    assert d["animation_subsets"] == a.subset_names() and d["shape_subsets"] == s.subset_names()
    assert d["non_estimable_animation_units"] == [model.animation_unit_names[i] for i in a.non_estimable]
    assert d["non_estimable_shape_units"] == [model.shape_unit_names[i] for i in s.non_estimable]
    assert len(a.estimable) + len(a.non_estimable) == model.n_animation_units


@pytest.mark.slow
def test_bench_json(model_path):
    """Every key of issue 11; CPU time per fit never exceeds its wall time (one thread)."""
    res = run("bench", "--faces", "3", "--repeat", "1", "--json", "--model", model_path)
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)
    keys = {"proposed_ms_median", "proposed_wall_ms_median", "reference_ms_median", "fit_many_faces_per_s",
            "fit_many_startup_s", "fit_many_cpu_ms_per_face", "eos_ms_median", "eos_no_contour_ms_median",
            "eos_ratio", "proposed_fixed_contour_ms_median", "methods"}
    assert keys <= set(d) and d["faces"] == 3 and d["repeat"] == 1
    assert d["proposed_ms_median"] > 0 and d["proposed_wall_ms_median"] > 0 and d["reference_ms_median"] > 0
    assert set(d["fit_many_faces_per_s"]) == {"1", "2"} and all(v > 0 for v in d["fit_many_faces_per_s"].values())
    assert set(d["fit_many_startup_s"]) == {"1", "2"} and all(v > 0 for v in d["fit_many_startup_s"].values())
    assert d["fit_many_faces"] == 1002  # the 3 faces repeated to at least 1,000 (steady state)
    assert "DLT-S-lambda" in d["methods"] and "A6-WP" in d["methods"]
    for name, m in d["methods"].items():
        assert m["cpu_ms_median"] > 0 and "ms_median" not in m, name  # the CPU figures only (no aliases)
        assert m["cpu_ms_median"] <= m["cpu_ms_p90"] and m["wall_ms_median"] <= m["wall_ms_p90"], name
        assert m["cpu_ms_median"] <= m["wall_ms_median"] * 1.05 + 0.05, name
        assert m["cpu_ms_p90"] <= m["wall_ms_p90"] * 1.05 + 0.05, name
    assert d["proposed_ms_median"] == d["methods"]["DLT-S-lambda"]["cpu_ms_median"]
    assert d["proposed_wall_ms_median"] == d["methods"]["DLT-S-lambda"]["wall_ms_median"]
    assert d["reference_ms_median"] == d["methods"]["A6-WP"]["cpu_ms_median"]
    try:
        import eos  # noqa: F401
    except ImportError:
        assert d["eos_ms_median"] is None and d["eos_no_contour_ms_median"] is None and d["eos_ratio"] is None
    else:
        assert d["eos_ms_median"] > 0 and d["eos_no_contour_ms_median"] > 0
        assert d["eos_ratio"] == d["eos_ms_median"] / d["proposed_ms_median"]


def test_bench_text_says_when_eos_is_missing(model_path):
    """Without eos the text output has one warning line on stderr; with it, the eos line on stdout."""
    res = run("bench", "--faces", "1", "--repeat", "1", "--method", "A6-WP", "--model", model_path)
    assert res.returncode == 0, res.stderr
    assert "A6-WP" in res.stdout and "fit_many (DLT-S-lambda" in res.stdout
    try:
        import eos  # noqa: F401
    except ImportError:
        assert res.stderr.count("warning: eos-py is not installed") == 1 and "eos fit_shape" not in res.stdout
    else:
        assert "eos fit_shape_and_pose on the same 1 faces" in res.stdout and "warning" not in res.stderr


def test_model_without_the_schemes_vertices_is_one_line(model, tmp_path):
    """A valid .wfm with fewer vertices than the iBUG table names: an error naming the file."""
    import numpy as np

    from candidefit.model.candide import CandideModel
    from candidefit.model.wfm import write_wfm

    n = 100
    small = CandideModel(model.vertices[:n], model.triangles[np.all(model.triangles < n, axis=1)],
                         model.shape_units[: 3 * n], model.animation_units[: 3 * n], model.shape_unit_names,
                         model.animation_unit_names, model.animation_unit_fap_units)
    path = write_wfm(small, tmp_path / "small.wfm")
    line = assert_one_error_line(run("subsets", "--model", path))
    assert str(path) in line and "has 100 vertices" in line


def test_numeric_warnings_do_not_reach_the_terminal(model_path, tmp_path):
    """Coordinates near the float limit overflow inside NumPy (a RuntimeWarning when warnings
    are shown); the terminal gets the one error line and nothing else."""
    rows = "\n".join(f"{(1 + i % 7) * 1e300:.17g} {(1 + i % 5) * 1e300:.17g}" for i in range(68))
    pts = tmp_path / "huge.pts"
    pts.write_text(f"version: 1\nn_points: 68\n{{\n{rows}\n}}\n")
    res = run("fit", "--landmarks", pts, "--image-size", "100", "100", "--model", model_path)
    assert "Warning" not in res.stderr
    assert_one_error_line(res)


# --- evaluate ---------------------------------------------------------------------------

def test_evaluate_output_onto_a_file_is_refused_before_the_run(model_path, tmp_path):
    pytest.importorskip("matplotlib")  # without it, -o is refused for that first
    target = tmp_path / "report.md"
    target.write_text("keep me")
    with _refused_before_the_run(tmp_path) as res:
        res.append(run("evaluate", "synthetic", "-o", target, "--model", model_path))
    line = assert_one_error_line(res[0])
    assert str(target) in line and target.read_text() == "keep me"


@contextmanager
def _refused_before_the_run(folder: Path):
    """Around one ``evaluate`` run that must be refused before the default 7,600-fit run starts
    (yields a list for the CompletedProcess): nothing on stdout (no report), no file added to
    ``folder``, and less CPU time in the child than the run would take (CPU time, not wall time,
    so that a loaded machine does not fail it; the run is minutes of CPU)."""
    import resource

    before, cpu0 = sorted(folder.rglob("*")), resource.getrusage(resource.RUSAGE_CHILDREN)
    out: list = []
    yield out
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    assert out[0].stdout == "", out[0].stdout[:500]
    assert sorted(folder.rglob("*")) == before
    assert (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime) < 30


def _unwritable_folder(tmp_path: Path) -> Path | None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        (ro / "probe").write_bytes(b"")
    except OSError:
        return ro / "report"
    ro.chmod(0o755)  # running as root: permissions do not stop us; try a kernel file system
    if Path("/sys").is_dir():
        try:
            (Path("/sys") / "candidefit-probe").mkdir()
        except OSError:
            return Path("/sys") / "candidefit-probe"
    return None


def test_evaluate_output_into_an_unwritable_folder_is_refused_before_the_run(model_path, tmp_path):
    pytest.importorskip("matplotlib")  # without it, -o is refused for that first
    target = _unwritable_folder(tmp_path)
    if target is None:
        pytest.skip("no unwritable folder available (root without a read-only /sys)")
    with _refused_before_the_run(tmp_path) as res:
        res.append(run("evaluate", "synthetic", "-o", target, "--model", model_path))
    assert "cannot write" in assert_one_error_line(res[0])


@pytest.mark.slow
def test_evaluate_jobs_capped_to_the_cpus_with_one_warning(model_path):
    from candidefit.evaluation.protocol import usable_cpus

    res = run("evaluate", "synthetic", "--jobs", "100", "--trials", "1", "--no-sweeps", "--variants", "A6-WP",
              "--json", "--model", model_path)
    assert res.returncode == 0, res.stderr
    n = usable_cpus()
    assert res.stderr.splitlines() == [f"candidefit: warning: --jobs 100 is more than the {n} usable CPUs; "
                                       f"using {n}"]
    assert json.loads(res.stdout)["jobs"] == min(100, n)


def _muct_csv() -> Path:
    from candidefit.evaluation.muct_data import default_muct_path

    return default_muct_path()


#: CPU seconds each process of a run must have used before it is interrupted: the workers (with
#: ``--jobs 2``) are then fitting, the process itself (``--jobs 1``) past its start-up and into the
#: faces. CPU time, not wall time, so that the moment is the same on a loaded machine.
READY_WORKER_CPU_S = 0.5
READY_MAIN_CPU_S = 3.0
#: Upper bound of the CPU time the process spends from the signal to its exit (on an idle machine
#: also its wall time; a loaded machine stretches only the wall time), and the wall-time limit
#: beyond which a run is taken to hang.
STOP_CPU_S = 5.0
HANG_S = 60.0


def _stat(pid: int) -> tuple[str, int, float] | None:
    """``(state, process group, own CPU seconds)`` of ``pid`` from /proc (None when it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return fields[0], int(fields[2]), (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _workers_of(pgid: int, leader: int) -> list[int]:
    """The live processes of group ``pgid`` other than its leader (the worker processes)."""
    return [p for p in _live_group_members(pgid) if p != leader]


def _wait_until_ready(proc, workers: int) -> None:
    """Wait (without a wall-time assumption) until ``proc`` is fitting: ``workers`` worker
    processes each with :data:`READY_WORKER_CPU_S` of CPU, or (no workers) the process itself
    with :data:`READY_MAIN_CPU_S`; fails if the run ends first or is not ready in :data:`HANG_S` x 4."""
    deadline = time.monotonic() + 4 * HANG_S
    while True:
        assert proc.poll() is None, "the run ended before it could be interrupted"
        if workers:
            cpu = [st[2] for w in _workers_of(proc.pid, proc.pid) if (st := _stat(w)) is not None]
            if len(cpu) >= workers and min(cpu) >= READY_WORKER_CPU_S:
                return
        else:
            st = _stat(proc.pid)
            if st is not None and st[2] >= READY_MAIN_CPU_S:
                return
        assert time.monotonic() < deadline, "the run did not start fitting"
        time.sleep(0.05)


def _interrupt_evaluate(model_path, args: list[str], group: bool, workers: int, tmp_path: Path,
                        sig: int = signal.SIGINT):
    """Start ``candidefit evaluate ARGS --json`` in a new session, wait until it is fitting
    (:func:`_wait_until_ready`), send ``sig`` (to the whole process group, as a terminal's
    Ctrl-C does, or to the process alone); returns the exit status, its stdout and stderr, and
    the CPU seconds of the process from the signal to its exit (read from /proc while it is a
    zombie, before it is reaped), and its process id (= its process group)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}
    out_path, err_path = tmp_path / "stdout", tmp_path / "stderr"
    # SIG_DFL: like a terminal's foreground job (a background job of a script, as CI may run
    # pytest, inherits SIGINT ignored, and candidefit then keeps ignoring it)
    with open(out_path, "wb") as fo, open(err_path, "wb") as fe:
        proc = subprocess.Popen([str(EXE), "evaluate", *args, "--json", "--model", str(model_path)],
                                stdout=fo, stderr=fe, start_new_session=True, env=env,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        _wait_until_ready(proc, workers)
        before = _stat(proc.pid)
        assert before is not None and before[0] != "Z", "the run ended before it could be interrupted"
        t0 = time.monotonic()
        if group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        while (st := _stat(proc.pid)) is not None and st[0] != "Z":  # exited, not yet reaped
            if time.monotonic() - t0 > HANG_S:
                pytest.fail(f"still running {HANG_S:g} s after the signal; stderr: {err_path.read_text()[-2000:]}")
            time.sleep(0.01)
        cpu = (st[2] if st is not None else math.inf) - before[2]
        proc.wait(HANG_S)
        return proc.returncode, out_path.read_text(), err_path.read_text(), cpu, proc.pid
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "killpg"), reason="needs POSIX process groups")
@pytest.mark.parametrize("run", [["synthetic", "--trials", "100"], ["prior"]], ids=["evaluate", "prior-study"])
def test_ctrl_c_stops_evaluate_with_workers_quickly(model_path, run, tmp_path):
    """SIGINT to the whole process group (what a terminal's Ctrl-C does) while 2 workers run
    (the evaluation's, the prior study's; sent once both are fitting): exit status 130 with one
    'interrupted' line, within 5 s of CPU time of the process (its wall time on an idle
    machine), and no worker left behind."""
    if "prior" in run and not _muct_csv().is_file():
        pytest.skip(f"the prior study needs the MUCT landmarks ({_muct_csv()})")
    code, out, err, cpu, pgid = _interrupt_evaluate(model_path, [*run, "--jobs", "2"], group=True, workers=2,
                                                    tmp_path=tmp_path)
    assert code == 130, err
    assert cpu < STOP_CPU_S, cpu
    assert err.splitlines() == ["candidefit: interrupted"], err
    assert out == ""
    deadline = time.monotonic() + HANG_S
    while _live_group_members(pgid):  # the workers went with it
        assert time.monotonic() < deadline, "worker processes outlived the interrupted run"
        time.sleep(0.05)


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "killpg"), reason="needs POSIX process groups")
def test_sigint_to_the_process_stops_evaluate_jobs_1(model_path, tmp_path):
    """SIGINT to the ``candidefit`` process alone during ``evaluate --jobs 1`` (the fits run in
    the process itself, sent once it is fitting): exit status 130, exactly one line on stderr,
    no traceback, nothing on stdout, within 5 s of CPU time."""
    code, out, err, cpu, pgid = _interrupt_evaluate(model_path, ["synthetic", "--jobs", "1", "--trials", "100"],
                                                    group=False, workers=0, tmp_path=tmp_path)
    assert code == 130, err
    assert err.splitlines() == ["candidefit: interrupted"] and "Traceback" not in err, err
    assert out == "" and cpu < STOP_CPU_S, (out, cpu)
    assert _live_group_members(pgid) == []


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "killpg"), reason="needs POSIX process groups")
@pytest.mark.parametrize("run", [["synthetic", "--jobs", "2", "--trials", "100"], ["prior", "--jobs", "2"],
                                 ["synthetic", "--jobs", "1", "--trials", "100"]],
                         ids=["jobs-2", "prior-study", "jobs-1"])
def test_sigterm_stops_evaluate_with_one_line_and_no_worker_left(model_path, run, tmp_path):
    """SIGTERM to the ``candidefit`` process alone (what ``kill PID`` sends) once it is fitting:
    exit status 143, exactly one 'interrupted (SIGTERM)' line, nothing on stdout, and no worker
    process left running (the workers' SIGTERM is theirs, not the caller's raising handler)."""
    if "prior" in run and not _muct_csv().is_file():
        pytest.skip(f"the prior study needs the MUCT landmarks ({_muct_csv()})")
    workers = 2 if "2" in run else 0
    code, out, err, cpu, pgid = _interrupt_evaluate(model_path, run, group=False, workers=workers,
                                                    tmp_path=tmp_path, sig=signal.SIGTERM)
    assert code == 143, err
    assert err.splitlines() == ["candidefit: interrupted (SIGTERM): the outputs written are complete, the "
                                "evaluation was not finished"], err
    assert out == "" and cpu < STOP_CPU_S, (out, cpu)
    deadline = time.monotonic() + HANG_S
    while left := _live_group_members(pgid):  # the workers went with it, not re-parented to PID 1
        if time.monotonic() > deadline:
            for pid in left:  # not left behind by the test either
                os.kill(pid, signal.SIGKILL)
            pytest.fail(f"worker processes {left} outlived the terminated run")
        time.sleep(0.05)


def _start_interruptible(args: list, tmp_path: Path, **kw) -> subprocess.Popen:
    """``candidefit ARGS`` in a new session with SIGINT's default handler (as a terminal's
    foreground job has it), TMPDIR in ``tmp_path``, stdout a pipe, stderr a file."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}
    env["TMPDIR"] = str(tmp_path)
    return subprocess.Popen([str(EXE), *map(str, args)], stdout=subprocess.PIPE, stderr=kw.pop("stderr"),
                            start_new_session=True, env=env,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL), **kw)


def _wait_for(proc, ready, what: str) -> None:
    """Poll ``ready()`` until true; fails if ``proc`` ends first or after :data:`HANG_S` x 4."""
    deadline = time.monotonic() + 4 * HANG_S
    while not ready():
        assert proc.poll() is None, f"the run ended before {what}"
        assert time.monotonic() < deadline, f"not {what} in time"
        time.sleep(0.02)


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(fcntl, "F_GETPIPE_SZ"), reason="needs F_GETPIPE_SZ (Linux)")
def test_json_to_a_slow_reader_is_whole_after_sigint(shared_dir, tmp_path):
    """``fit PHOTOS --json`` (115 kB of JSON) into a pipe nobody reads yet: once the pipe is full
    (the write blocked), SIGINT; then the reader reads. stdout is the whole object (never the
    first 64 KiB of it), and the run ends interrupted (130, one line)."""
    import termios

    pytest.importorskip("dlib", reason="fitting photos needs the detect extra")

    photos = [shared_dir / "images" / n for n in ("einstein.jpg", "image_0010.png", "obama.jpg")]
    with open(tmp_path / "stderr", "wb") as fe:
        proc = _start_interruptible(["fit", *photos, "--json", "-o", tmp_path / "out"], tmp_path, stderr=fe)
    try:
        fd = proc.stdout.fileno()
        size = fcntl.fcntl(fd, fcntl.F_GETPIPE_SZ)

        def pipe_full() -> bool:
            return int.from_bytes(fcntl.ioctl(fd, termios.FIONREAD, b"\0" * 4), sys.byteorder) >= size

        _wait_for(proc, pipe_full, "writing its JSON")
        proc.send_signal(signal.SIGINT)
        time.sleep(0.5)  # the signal is taken while the write is blocked
        out = proc.stdout.read()
        assert proc.wait(HANG_S) == 130
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert len(json.loads(out)["images"]) == 3  # the whole object
    err = (tmp_path / "stderr").read_text()
    assert err.splitlines()[-1:] == ["candidefit: interrupted"] and "Traceback" not in err, err


@pytest.mark.slow
def test_bench_video_interrupted_is_no_result(shared_dir, tmp_path):
    """``bench video --json``, SIGINT while it tracks (its table's temporary file exists): exit
    130, one 'interrupted' line, nothing on stdout (the frames done are not the benchmark's
    figures)."""
    pytest.importorskip("dlib", reason="bench video needs the detect extra")
    video = shared_dir / "videos" / "WolfgangLanger_Pexels.mp4"
    with open(tmp_path / "stderr", "wb") as fe:
        proc = _start_interruptible(["bench", "video", video, "--detector", "dlib", "--json"], tmp_path,
                                    stderr=fe)
    try:
        _wait_for(proc, lambda: any(tmp_path.glob("*/.candidefit-tmp-*.csv")), "tracking")
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=HANG_S)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130 and out == b""
    assert (tmp_path / "stderr").read_text().splitlines() == ["candidefit: interrupted"]


def _live_group_members(pgid: int) -> list[int]:
    """Processes of group ``pgid`` that are not zombies (from /proc; empty without /proc)."""
    live = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            live.append(int(stat.parent.name))
    return live


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs os.mkfifo (POSIX)")
def test_track_source_fifo_is_refused_at_once(tmp_path):
    """``track --source FIFO``: OpenCV's open of a FIFO waits for a writer in C code that no
    signal handler interrupts; it is refused before anything is loaded (one line, status 2, in
    far less than the bound, which only catches the hang), and -o is not created."""
    os.mkfifo(tmp_path / "pipe.mp4")
    line = assert_one_error_line(run("track", "--source", tmp_path / "pipe.mp4", "-o", tmp_path / "out",
                                     timeout=30))
    assert line == (f"candidefit: error: --source '{tmp_path / 'pipe.mp4'}': is a FIFO (named pipe), "
                    "not a video file or camera device")
    assert not (tmp_path / "out").exists()


def test_unreadable_file_is_one_line(tmp_path):
    p = tmp_path / "locked.wfm"
    p.write_text("# VERTEX LIST:\n")
    p.chmod(0)
    if os.access(p, os.R_OK):
        pytest.skip("running with privileges that read any file (root)")
    line = assert_one_error_line(run("model", "install", p))
    assert "is not readable" in line or "cannot read" in line
