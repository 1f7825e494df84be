"""python -m sim tune: the search space read from the tunable build, the objective's handling of a
collision, and studies on a real Dask cluster (a scheduler and two workers started here as separate
processes on loopback): trials on both workers, the study process killed and resumed without
repeating a finished trial, a worker killed mid-trial. The solver is built into a temporary folder
(never into generated/); every process started here is stopped here, each wait is bounded."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from sim.solvers import solvers_available

from support import ROOT

BATTERY = ["cylinder", "two_walls"]
DEFAULT_QX = [2.0, 2.0, 40.0, 5.0, 5.0, 5.0, 8.0, 8.0]

pytestmark = pytest.mark.skipif(not solvers_available(), reason="codegen or examples/uav_nav.py not available")
optuna = pytest.importorskip("optuna")
distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def gen(tmp_path_factory):
    from sim.variants import ensure_variant
    d = tmp_path_factory.mktemp("generated_tune")
    return d, ensure_variant("tune", d)


@pytest.fixture(scope="module")
def desc(gen):
    from sim.tune import SolverDescription
    return SolverDescription.from_folder(gen[1])


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _stop(proc, timeout=10.0):
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout)


def _start_worker(sched_file, name, log):
    return subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file", str(sched_file),
                             "--nthreads", "1", "--no-nanny", "--no-dashboard", "--host", "127.0.0.1",
                             "--name", name], cwd=ROOT, env=_env(), stdout=log, stderr=subprocess.STDOUT)


def _wait_workers(client, n, timeout=60.0):
    t0 = time.monotonic()
    while len(client.scheduler_info(n_workers=-1)["workers"]) < n:
        assert time.monotonic() - t0 < timeout, f"fewer than {n} Dask workers after {timeout} s"
        time.sleep(0.2)
    return client.scheduler_info(n_workers=-1)["workers"]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A Dask scheduler and two workers, each its own process, on 127.0.0.1."""
    from distributed import Client
    d = tmp_path_factory.mktemp("dask")
    sched_file = d / "scheduler.json"
    log = open(d / "dask.log", "w")
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file)],
                              cwd=ROOT, env=_env(), stdout=log, stderr=subprocess.STDOUT)]
    try:
        t0 = time.monotonic()
        while not sched_file.exists():
            assert procs[0].poll() is None and time.monotonic() - t0 < 30, (d / "dask.log").read_text()
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:"), address
        procs += [_start_worker(sched_file, f"w{i}", log) for i in (1, 2)]
        client = Client(address, timeout="20s")
        _wait_workers(client, 2)
        yield {"address": address, "file": sched_file, "client": client, "log": log, "dir": d}
        client.close()
    finally:
        for p in reversed(procs):
            _stop(p)
        log.close()


def _tune(out, gen, *extra, trials=4):
    return [sys.executable, "-m", "sim", "tune", *BATTERY, "--trials", str(trials), "--out", str(out),
            "--generated", str(gen[0]), *extra]


def _study(out):
    return optuna.load_study(study_name="tune", storage=f"sqlite:///{Path(out) / 'study.db'}")


def _complete(out):
    try:
        return [t for t in _study(out).trials if t.state.name == "COMPLETE"]
    except Exception:  # noqa: BLE001 - the database is being created
        return []


def _wait_for(pred, timeout, what):
    t0 = time.monotonic()
    while not pred():
        assert time.monotonic() - t0 < timeout, f"timed out after {timeout} s waiting for {what}"
        time.sleep(0.02)


# ---------------------------------------------------------------------------------- the space
def test_space_comes_from_the_build(desc, tmp_path):
    from codegen.binding import RUNTIME_SETTINGS

    from sim.tune import TuneError, default_space, load_space, make_setup
    dims = {d.name: d for d in default_space(desc)}
    assert desc.weights["qx"] == DEFAULT_QX and len(dims) == 8 + 3 + 3
    assert dims["qx.2"].low == pytest.approx(4.0) and dims["qx.2"].high == pytest.approx(400.0) and dims["qx.2"].log
    full = {d.name: d for d in default_space(desc, with_settings=True)}
    settings = {n[len("setting."):] for n in full if n.startswith("setting.")}
    assert settings and settings <= set(RUNTIME_SETTINGS) and "time_budget_ms" not in settings
    assert {f"group.penalty_scale.{g}" for g in desc.groups} <= set(full)
    if "penalty_factor" in settings:            # clipped to what the settings validation accepts
        assert 1.0 < full["setting.penalty_factor"].low < desc.settings["penalty_factor"]
    space_file = tmp_path / "space.toml"
    space_file.write_text('[weights]\nqdu = false\n"qx.2" = [10, 100]\n"qu.0" = 7.5\n'
                          '[settings]\ninitial_penalty = {low = 100, high = 5000, log = false}\n')
    sp = load_space(desc, space_file)
    names = {d.name: d for d in sp.dims}
    assert not any(n.startswith("qdu") for n in names) and sp.fixed == {"qu.0": 7.5}
    assert (names["qx.2"].low, names["qx.2"].high) == (10.0, 100.0)
    assert not names["setting.initial_penalty"].log
    setup = make_setup({**sp.fixed, "qx.2": 55.0, "setting.initial_penalty": 300.0, "group.penalty_scale.rate": 2.0},
                       desc)
    assert setup.weights["qx"][2] == 55.0 and setup.weights["qu"][0] == 7.5 and setup.weights["qdu"] == [10.0, 20.0, 20.0]
    assert setup.settings == {"initial_penalty": 300.0}
    assert setup.groups["penalty_scale"]["rate"] == 2.0 and setup.groups["penalty_scale"]["obstacles"] == 1.0
    assert setup.groups["factor"]["rate"] == desc.settings["penalty_factor"]
    # the default trial is the build's own schedule: no per-group schedules switched on
    plain = make_setup(load_space(desc, None, with_settings=True).defaults(), desc)
    assert plain.groups is None and plain.weights == desc.weights
    for text, msg in [('[weights]\nqz = [1, 2]\n', "unknown name 'qz"), ('[weights]\n"qx.8" = [1, 2]\n', "out of range"),
                      ('[weights]\nqx = [5, 1]\n', "low < high"), ('[weights]\nqx = [0, 1]\n', "low > 0"),
                      ('[knobs]\nx = 1\n', "unknown table"), ('[settings]\nlbfgs_mem = [1, 2]\n', "unknown run-time"),
                      ('[settings]\npenalty_factor = [0.5, 8]\n', "invalid setting values"),
                      ('[groups]\n"penalty_scale.walls" = [1, 2]\n', "unknown constraint group"),
                      ('[weights]\nqx = "big"\n', "expected [low, high]"), ("[weights\n", "not valid TOML")]:
        space_file.write_text(text)
        with pytest.raises(TuneError, match=msg.replace("[", r"\[")):
            load_space(desc, space_file)


def test_bad_options_are_named(gen, tmp_path):
    r = subprocess.run(_tune(tmp_path / "a", gen, "--holdout", "cylinder"), cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2 and "also in the battery" in r.stderr, r.stderr
    r = subprocess.run(_tune(tmp_path / "b", gen, trials=-1), cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--trials" in r.stderr, r.stderr
    r = subprocess.run(_tune(tmp_path / "c", gen) + ["nowhere.json"], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "nowhere" in r.stderr, r.stderr
    assert not (tmp_path / "a" / "study.db").exists() and not (tmp_path / "c" / "study.db").exists()


# ------------------------------------------------------------------------ the collision objective
def test_a_colliding_trial_is_infeasible_even_when_faster(gen, desc, tmp_path):
    """Large position weights with a solver allowed deep into the margins (constraint tolerance
    0.3 m, a tiny obstacle penalty) cut the corner between the two walls: faster, and into a wall.
    (The default formulation keeps the margins whatever the weights: position weights of 1000 do
    not collide there.)"""
    from sim.tune import Battery, TuneConfig, fly_trial, make_setup, read_battery, run_study, score
    battery = read_battery(["two_walls"])
    assert isinstance(battery, Battery)
    collide = {"qx.0": 200.0, "qx.1": 200.0, "setting.constraint_tolerance": 0.3,
               "group.penalty_scale.obstacles": 1e-3}
    weights_only = fly_trial(make_setup({"qx.0": 200.0, "qx.1": 200.0}, desc), battery, str(gen[1]))["runs"]
    assert not weights_only[0]["collision"] and weights_only[0]["min_clearance_m"] > 0.38
    runs_d = fly_trial(make_setup({}, desc), battery, str(gen[1]))["runs"]
    runs_c = fly_trial(make_setup(collide, desc), battery, str(gen[1]))["runs"]
    sd, sc = score(runs_d), score(runs_c)
    assert runs_c[0]["collision"] and runs_c[0]["min_clearance_m"] < 0.3 and not runs_d[0]["collision"]
    assert runs_c[0]["reached"] and sc.objective < sd.objective - 2.0, (sc.objective, sd.objective)
    assert sd.feasible and sd.constraints == (0.0, 0.0, 0.0, 0.0) and 0 <= sd.max_violation < 0.01
    assert not sc.feasible and sc.collisions == 1 and sc.constraints[0] == 1.0 and sc.constraints[1] > 0.05
    # in a study (embedded local cluster, one worker): the faster colliding trial is never the best
    space = tmp_path / "space.toml"
    space.write_text('[weights]\n"qx.0" = [0.2, 400]\n"qx.1" = [0.2, 400]\n[settings]\nconstraint_tolerance = [0.001, 0.3]\n'
                     '[groups]\n"penalty_scale.obstacles" = [0.001, 10]\n')
    out = tmp_path / "study"
    res = run_study(TuneConfig(scenarios=["two_walls"], out=out, trials=2, workers=1, space=space,
                               generated_dir=gen[0], report=False), enqueue=[collide])
    assert res.complete == 2 and res.finished == 2
    assert res.best["number"] == 0 and res.best["role"] == "default"
    trials = {t.number: t for t in _study(out).trials}
    assert trials[1].params["qx.0"] == 200.0 and trials[1].value < trials[0].value
    assert trials[1].constraints["collisions"] == 1.0 and not trials[1].user_attrs["feasible"]
    best = tomllib.loads((out / "best.toml").read_text())
    assert best["Qx"] == DEFAULT_QX
    rows = (out / "trials.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[2].split(",")[3] == "False"


# ------------------------------------------------------------------------- on a Dask cluster
def test_study_runs_on_both_workers_and_resumes_after_a_kill(cluster, gen, tmp_path):
    out = tmp_path / "study"
    proc = subprocess.Popen(_tune(out, gen, "--scheduler", cluster["address"], "--no-report", trials=40),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        _wait_for(lambda: len(_complete(out)) >= 4 or proc.poll() is not None, 120, "4 complete trials")
        assert proc.poll() is None, "the study finished before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        _stop(proc)
    before = _study(out).trials
    done = {t.number: (t.params, t.value, t.datetime_complete) for t in before if t.state.name == "COMPLETE"}
    running = [t.number for t in before if t.state.name == "RUNNING"]
    assert len(done) >= 4 and done[0][0]["qx.0"] == 2.0           # trial 0: the defaults
    workers = {t.user_attrs["worker"] for t in before if t.state.name == "COMPLETE"}
    assert workers == set(cluster["client"].scheduler_info(n_workers=-1)["workers"]), workers
    r = subprocess.run(_tune(out, gen, "--scheduler", cluster["address"], trials=3), cwd=ROOT,
                       capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    after = _study(out).trials
    for n, (params, value, when) in done.items():                   # finished trials untouched
        t = after[n]
        assert t.state.name == "COMPLETE" and t.params == params and t.value == value and t.datetime_complete == when
    new = [t for t in after[len(before):]]
    assert len(new) == 3 and all(t.state.name == "COMPLETE" for t in new), [t.state.name for t in new]
    finished_params = [json.dumps(p, sort_keys=True) for p, _, _ in done.values()]
    assert not any(json.dumps(t.params, sort_keys=True) in finished_params for t in new)   # none repeated
    for n in running:                                               # interrupted: failed, queued again
        assert after[n].state.name == "FAIL" and "interrupted" in after[n].user_attrs["error"]
    retried = [t for t in new if "retry_of" in t.user_attrs]
    assert {t.user_attrs["retry_of"] for t in retried} == set(running[:3])
    assert f"{len(done)} trials complete before ({len(running)} failed)" in r.stdout
    assert "ETA" in r.stdout and "best" in r.stdout
    lines = (out / "trials.csv").read_text().splitlines()
    assert len(lines) == len(after) + 1 and "worker" in lines[0] and "duration_s" in lines[0]
    if (out / "best.toml").exists():                                # rebuild format of the tuning file
        from sim.solvers import _example
        best = tomllib.loads((out / "best.toml").read_text())
        assert len(best["Qx"]) == 8 and len(best["Qu"]) == 3 and len(best["Qdu"]) == 3
        _example().make_problem(tuning=best)
    report = (out / "report.md").read_text()
    assert (out / "history.png").stat().st_size > 1000 and (out / "pareto.png").stat().st_size > 1000
    assert "## Best trial against the defaults" in report or "No feasible trial" in report


def test_a_worker_killed_mid_trial_costs_that_trial_only(cluster, gen, tmp_path):
    client = cluster["client"]
    log = cluster["log"]
    victim = _start_worker(cluster["file"], "victim", log)
    try:
        infos = _wait_workers(client, 3)
        vaddr = next(a for a, w in infos.items() if w.get("name") == "victim")
        out = tmp_path / "study"
        proc = subprocess.Popen(_tune(out, gen, "--scheduler", cluster["address"], "--no-report", trials=10),
                                cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            keys: list[str] = []

            def victim_busy():
                keys[:] = [str(k) for k in client.processing(workers=[vaddr]).get(vaddr, ())
                           if str(k).startswith("tune-trial-")]
                return bool(keys) or proc.poll() is not None
            _wait_for(victim_busy, 120, "a trial on the victim worker")
            assert keys, "the study ended before a trial ran on the victim worker"
            victim.send_signal(signal.SIGKILL)
            victim.wait(10)
            killed = int(keys[0].split("-")[2])
            stdout, _ = proc.communicate(timeout=180)
        finally:
            _stop(proc)
        assert proc.returncode == 0, stdout
        trials = _study(out).trials
        assert len(trials) == 10 and all(t.state.is_finished() for t in trials)
        t = trials[killed]
        # the trial that was on the victim ran again on another worker (or is marked failed)
        assert t.state.name == "FAIL" or t.user_attrs["worker"] != vaddr, (t.state, t.user_attrs.get("worker"))
        others = [x for x in trials if x.number != killed]
        assert all(x.state.name == "COMPLETE" for x in others), [x.state.name for x in others]
        assert "10 trials run" in stdout
    finally:
        _stop(victim)


def test_timeout_stops_starting_trials(cluster, gen, tmp_path):
    out = tmp_path / "study"
    t0 = time.monotonic()
    r = subprocess.run(_tune(out, gen, "--scheduler", cluster["address"], "--no-report", "--timeout-s", "3",
                             trials=1000), cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    n = len(_study(out).trials)
    assert 1 <= n < 1000 and "--timeout-s 3 reached" in r.stdout, r.stdout
    assert all(t.state.is_finished() for t in _study(out).trials)
    assert time.monotonic() - t0 < 90


def test_one_tune_process_per_study_folder(gen, tmp_path):
    from sim.tune import TuneConfig, TuneError, _Lock, run_study
    out = tmp_path / "study"
    out.mkdir()
    lock = _Lock(out)
    try:
        with pytest.raises(TuneError, match="in use by another tune process"):
            run_study(TuneConfig(scenarios=["cylinder"], out=out, trials=1, workers=1, generated_dir=gen[0]))
    finally:
        lock.release()
    assert not (out / "study.db").exists()


def test_a_worker_with_other_sources_refuses_the_trial(gen, desc):
    from sim.tune import _solver_folder
    assert _solver_folder(str(gen[1]), desc.sources, None) == str(gen[1])
    with pytest.raises(RuntimeError, match="differ from the tune process"):
        _solver_folder(str(gen[1]), "0" * 64, None)


def test_a_relaxed_constraint_group_is_infeasible(gen, desc):
    """A solver allowed 3 cm into the obstacles' margin (constraint tolerance 0.03 m, a tiny
    obstacle penalty) plans into it: the violation it reports, in metres, rejects the trial."""
    from sim.tune import fly_trial, make_setup, read_battery, score
    battery = read_battery(["cylinder"])
    relaxed = fly_trial(make_setup({"setting.constraint_tolerance": 0.03, "group.penalty_scale.obstacles": 0.01},
                                   desc), battery, str(gen[1]), desc.sources)
    r = relaxed["runs"][0]
    assert r["reached"] and not r["collision"] and r["max_violation_obstacles"] > 0.01, r
    s = score(relaxed["runs"], min_clearance=0.0)  # the violation alone decides
    assert not s.feasible and s.constraints[:3] == (0.0, 0.0, 0.0) and s.constraints[3] > 0.0
    assert score(relaxed["runs"], min_clearance=0.0, max_violation=1.0).feasible


def test_ask_tell_loop_against_an_in_process_executor(gen, desc, tmp_path):
    """The loop needs only the `Executor` interface: an executor that runs each trial in this
    process (no Dask) gets 3 trials, one of them raising; progress comes through the callback."""
    from sim.tune import TuneConfig, load_space, open_study, read_battery, run_trials, write_outputs
    from sim.tune.study import _study_meta

    class Done:
        def __init__(self, fn, args):
            try:
                self.value, self.exc = fn(*args), None
            except Exception as exc:  # noqa: BLE001 - handed to the loop as the future's error
                self.value, self.exc = None, exc

        def result(self):
            if self.exc is not None:
                raise self.exc
            return self.value

    class InProcess:
        def __init__(self):
            self.calls = 0

        def submit(self, fn, *args, key=None):
            self.calls += 1
            if self.calls == 2:     # the second trial's worker "dies"
                return Done(lambda *a: (_ for _ in ()).throw(RuntimeError("worker lost")), args)
            return Done(fn, args)

        def wait(self, futures, timeout):
            return set(futures)

        def slots(self):
            return 1

        def close(self):
            pass

    cfg = TuneConfig(scenarios=["cylinder"], out=tmp_path, trials=3, max_time_s=12.0)
    battery = read_battery(cfg.scenarios, max_time_s=cfg.max_time_s)
    space = load_space(desc)
    space.fixed["setting.time_budget_ms"] = 0.0   # no time budget: the verdicts do not depend on the load
    lines = []
    study = open_study(tmp_path, space, _study_meta(space, battery, cfg), cfg.seed, say=lines.append)
    ex = InProcess()
    loop = run_trials(study, ex, space, desc, battery, str(gen[1]), None, cfg, say=lines.append)
    assert (loop.started, loop.finished, ex.calls) == (3, 3, 3)
    states = [t.state.name for t in study.trials]
    assert states == ["COMPLETE", "FAIL", "COMPLETE"], states
    assert study.trials[1].user_attrs["error"] == "RuntimeError: worker lost"
    assert study.trials[0].user_attrs["role"] == "default" and study.trials[0].user_attrs["feasible"]
    assert all(t.user_attrs["time_bound_fraction"] == 0.0 for t in study.trials if t.state.name == "COMPLETE")
    assert any(s.startswith(f"[{n}/3] trial 0 on local:") for n in (1, 2) for s in lines), lines
    assert any(s.startswith("trial 1 failed: RuntimeError: worker lost") for s in lines), lines
    rows, best, default, files = write_outputs(tmp_path, study, space, desc)
    assert len(rows) == 3 and default["number"] == 0 and best is not None and best["state"] == "COMPLETE"
    assert (tmp_path / "trials.csv").read_text().count("\n") == 4 and "best_toml" in files


def test_a_trial_flies_the_guide_when_asked(gen, desc):
    """`tune --guide`: every run of a trial is flown by the NMPC with the global guide; the study's
    stored options name it, so a study is not resumed with the guide switched."""
    from sim.tune import fly_trial, make_setup, read_battery
    from sim.tune.study import TuneConfig, _read_batteries
    battery = read_battery(["u_trap"], guide=True, max_time_s=2.0)
    runs = fly_trial(make_setup({}, desc), battery, str(gen[1]), desc.sources)["runs"]
    assert runs[0]["controller"] == "nmpc+guide" and runs[0]["guide_plans"] >= 1, runs[0]
    assert runs[0]["guide_time_max_ms"] >= runs[0]["guide_time_median_ms"] > 0
    plain = fly_trial(make_setup({}, desc), read_battery(["u_trap"], max_time_s=2.0), str(gen[1]), desc.sources)["runs"]
    assert plain[0]["controller"] == "nmpc" and plain[0]["guide_plans"] == 0
    b, _ = _read_batteries(TuneConfig(scenarios=["u_trap"], guide=True))
    assert b.guide
    # a study stored before the option existed flew without the guide: resumed without it, refused with it
    import types
    from sim.tune import TuneError
    from sim.tune.study import _check_resumed
    meta = {"space": [], "scenarios": ["u_trap"], "perceptions": ["ideal"], "escape": False, "seed_runs": 0,
            "max_time_s": None, "min_clearance": 0.38, "max_violation": 0.01, "sources": None}
    old = types.SimpleNamespace(user_attrs={"meta": meta})
    _check_resumed(old, dict(meta, guide=False), Path("study"), print)
    with pytest.raises(TuneError, match="another guide"):
        _check_resumed(old, dict(meta, guide=True), Path("study"), print)
