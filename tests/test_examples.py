"""Every script in examples/ runs, with a small budget, and prints or writes the numbers it promises.

The scripts run as a user runs them (``python examples/NAME.py ...`` in a fresh process, from a
temporary folder).  Benchmarks are checked for their output's content, never for timings.
"""
from __future__ import annotations

import importlib.util
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cellenv import cli
from cellenv.recording import load_trajectory

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "examples"
#: examples tested elsewhere (train_ppo*.py and shape_study.py have their own tests, owned with them)
TESTED_ELSEWHERE = {"train_ppo.py", "train_ppo_flow.py", "train_ppo_shape.py", "train_ppo_selfpol.py",
                    "train_ppo_pore.py", "train_ppo_maze.py",
                    "shape_study.py", "population_migration.py"}
COVERED = {"replay.py", "validate_paper_appendix.py", "sweep.py", "steer_to_target.py", "record_run.py",
           "bench_step.py", "bench_viscous_mg.py", "bench_semi_implicit.py", "bench_env.py", "bench_recording.py", "bench_recording_training.py",
           "bench_remesh.py",
           "readme_figure.py", "recording_screenshots.py", "bench_population.py", "population_doublet.py",
           "self_polarization.py"}
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def run_example(name: str, *args, cwd, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python examples/NAME args`` with one BLAS thread, this checkout first on the path."""
    env = dict(os.environ)
    env.update(OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", OMP_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    return subprocess.run([sys.executable, str(EXAMPLES / name), *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)


def ok(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 0, f"exit {proc.returncode}\nstdout:\n{proc.stdout[-3000:]}\nstderr:\n{proc.stderr[-3000:]}"
    return proc.stdout


def load_example(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{Path(name).stem}", EXAMPLES / name)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def is_png(path: Path) -> bool:
    return path.is_file() and path.read_bytes()[:8] == PNG_MAGIC


def test_every_example_has_a_test():
    scripts = {p.name for p in EXAMPLES.glob("*.py")} - TESTED_ELSEWHERE
    assert scripts <= COVERED, f"examples without a test in {Path(__file__).name}: {sorted(scripts - COVERED)}"
    assert COVERED <= scripts, f"tested examples that no longer exist: {sorted(COVERED - scripts)}"


# ------------------------------------------------------------------------------------------------
# replay.py
# ------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """``cellenv run migration`` shortened to 40 steps (every 10th recorded: 5 frames, 642 vertices)."""
    d = tmp_path_factory.mktemp("replay") / "demo"
    assert cli.main(["run", "migration", "--out", str(d), "--steps", "40", "--every", "10", "--quiet"]) == 0
    return d


def test_replay_mcap_plots_and_summarizes(recording, tmp_path):
    out = json.loads(ok(run_example("replay.py", recording / "run.mcap", "--json", cwd=tmp_path)))
    traj = load_trajectory(recording / "run.mcap")
    assert out["format"] == "mcap" and out["frames"] == len(traj) == 5
    assert out["duration"] == pytest.approx(traj.time[-1] - traj.time[0], rel=1e-12)
    assert out["distance_travelled"] == pytest.approx(np.linalg.norm(traj.centroid[-1] - traj.centroid[0]), rel=1e-12)
    assert out["closed_form_speed"] == pytest.approx(2 * 0.4 / (0.5 * 10.0), rel=1e-12)
    # 642 vertices: the discretisation error of the speed is 0.76 % (README, `cellenv validate migration`)
    assert abs(out["mean_speed_rel_error"]) < 0.01
    assert out["frame_speed_min"] <= out["mean_speed"] <= out["frame_speed_max"]
    png = recording / "run.mcap.png"                      # default: next to the recording
    assert out["png"] == str(png) and is_png(png)


def test_replay_rrd_matches_mcap_within_float32(recording, tmp_path):
    png = tmp_path / "plots" / "rrd.png"
    text = ok(run_example("replay.py", recording / "run.rrd", "--out", png, cwd=tmp_path))
    assert is_png(png)
    m = re.search(r"(\d+) frames, duration ([\d.eE+-]+) τ", text)
    assert m and int(m.group(1)) == 5
    speed = float(re.search(r"mean speed ([\d.eE+-]+) l/τ", text).group(1))
    traj = load_trajectory(recording / "run.mcap")
    assert speed == pytest.approx(traj.distance_travelled() / traj.duration(), rel=1e-5)   # float32 positions
    assert "closed form" in text and "relative error" in text


def test_replay_names_a_missing_or_foreign_file(tmp_path):
    proc = run_example("replay.py", tmp_path / "nothing.mcap", cwd=tmp_path)
    assert proc.returncode == 2 and "nothing.mcap" in proc.stderr and "no such recording" in proc.stderr
    foreign = tmp_path / "notes.mcap"
    foreign.write_text("not a recording\n")
    proc = run_example("replay.py", foreign, cwd=tmp_path)
    assert proc.returncode == 2 and "notes.mcap" in proc.stderr and "not an MCAP or rerun" in proc.stderr
    assert "Traceback" not in proc.stderr


# ------------------------------------------------------------------------------------------------
# validate_paper_appendix.py
# ------------------------------------------------------------------------------------------------

def test_paper_appendix_quick(tmp_path):
    out = tmp_path / "appendix"
    text = ok(run_example("validate_paper_appendix.py", "--quick", "--out", out, cwd=tmp_path))
    assert "all checks passed" in text
    assert is_png(out / "a1_poiseuille.png") and is_png(out / "a2_remesh_gaps.png")
    doc = json.loads((out / "appendix.json").read_text())
    assert doc["passed"] is True

    # A1: v_max and the profile RMS meet the closed form to solver.validation.cases's tolerances
    # (1 % and 2 % of v_max), on the regular lattice and on the jittered one
    rows = {r["quantity"]: r for r in doc["A1"]["rows"]}
    for tag in ("", " (jitter 0.2)"):
        vmax, rms = rows["v_max" + tag], rows["profile_rms/v_max" + tag]
        assert vmax["tolerance"] == 0.01 and rms["tolerance"] == 0.02
        assert vmax["rel_error"] <= 0.01 and rms["rel_error"] <= 0.02
        assert vmax["expected"] == pytest.approx(0.01 * 21.1 ** 2 / 32.0, rel=1e-12)   # f L_y²/(32 η_s)
        assert rows["max|v_z|/v_max" + tag]["rel_error"] <= 1e-10                      # stays in the plane
    assert rows["profile_rms/v_max"]["rel_error"] < 1e-9          # regular lattice: nodally exact
    assert rows["profile_rms/v_max (jitter 0.2)"]["rel_error"] > 1e-6   # jittered: a real discretisation error

    # A2: the gap correction makes every mean gap smaller (at least halves it), per l_d and λ
    runs = doc["A2"]["runs"]
    by = {(r["l_d"], r["lambda"], r["correction"]): r for r in runs}
    assert {(r["l_d"], r["lambda"]) for r in runs} == {(l, lam) for l in (2.0, 1.0) for lam in (0.1, 0.01, 0.001)}
    for (l_d, lam, corr), on in by.items():
        if not corr:
            continue
        off = by[(l_d, lam, False)]
        assert on["passes"] == off["passes"] == 12 and len(on["gaps"]) == 12
        for k, q in enumerate(doc["A2"]["gap_quantities"]):
            assert on["mean"][k] < 0.5 * off["mean"][k], (l_d, lam, q, on["mean"][k], off["mean"][k])
            assert np.mean(np.array(on["gaps"])[:, k]) == pytest.approx(on["mean"][k], rel=1e-12)
        if l_d <= 1.0 and lam <= 0.01:
            assert max(on["mean"]) <= 1e-5
    assert "A2 remeshing gaps" in text and "A1 planar Poiseuille" in text


# ------------------------------------------------------------------------------------------------
# sweep.py
# ------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def stdlib_sweep(tmp_path_factory):
    """The default 3 × 3 grid (Γ₁ 0.2, 0.4, 0.8 × ζ_s 0, 1, 4; 5 τ each) on 2 local processes."""
    d = tmp_path_factory.mktemp("sweep")
    text = ok(run_example("sweep.py", "--workers", 2, "--out", d / "stdlib", cwd=d))
    return text, json.loads((d / "stdlib" / "sweep.json").read_text()), d


def test_sweep_stdlib_speeds_meet_the_closed_form(stdlib_sweep):
    text, doc, d = stdlib_sweep
    rows = doc["rows"]
    assert len(rows) == 9 and {(r["gamma1"], r["zeta_s"]) for r in rows} == \
        {(g, z) for g in (0.2, 0.4, 0.8) for z in (0.0, 1.0, 4.0)}
    for r in rows:
        assert r["expected"] == pytest.approx(2 * r["gamma1"] * 10.0 / (0.5 * 100.0 + 6 * r["zeta_s"]), rel=1e-12)
        assert r["rel_error"] == pytest.approx(r["speed"] / r["expected"] - 1.0, rel=1e-12)
        # measured at 642 vertices: -0.76 % (ζ_s = 0), -0.68 % (1), -0.52 % (4); the closed form is for
        # the continuum, so the discrete cell is slightly slower
        assert -0.01 < r["rel_error"] < 0.0, r
        assert r["direction_error_deg"] < 0.01 and r["volume_drift"] < 1e-4 and r["n_vertices"] == 642
    assert is_png(d / "stdlib" / "sweep.png")
    assert "largest |relative error|" in text


def test_sweep_task_is_the_same_in_process(stdlib_sweep):
    sweep = load_example("sweep.py")
    row = next(r for r in stdlib_sweep[1]["rows"] if r["gamma1"] == 0.4 and r["zeta_s"] == 1.0)
    assert sweep.run_point(0.4, 1.0, 5.0, 3) == row               # bitwise: the solver is deterministic


def test_sweep_dask_local_is_bitwise_identical(stdlib_sweep):
    pytest.importorskip("distributed")
    _, doc, d = stdlib_sweep
    text = ok(run_example("sweep.py", "--dask", "local", "--workers", 2, "--out", d / "dask", cwd=d))
    dask_doc = json.loads((d / "dask" / "sweep.json").read_text())
    assert "LocalCluster" in dask_doc["settings"]["executor"] and "LocalCluster" in text
    assert dask_doc["rows"] == doc["rows"]                       # every float equal, not approximately


def test_sweep_on_a_dask_scheduler_address(stdlib_sweep):
    distributed = pytest.importorskip("distributed")
    _, doc, d = stdlib_sweep
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                                  env={"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}) as cluster:
        ok(run_example("sweep.py", "--dask", cluster.scheduler_address, "--gamma1", 0.2, 0.8, "--zeta-s", 1,
                       "--out", d / "address", cwd=d))
    rows = json.loads((d / "address" / "sweep.json").read_text())["rows"]
    ref = {(r["gamma1"], r["zeta_s"]): r for r in doc["rows"]}
    assert [r["gamma1"] for r in rows] == [0.2, 0.8]
    assert all(r == ref[(r["gamma1"], r["zeta_s"])] for r in rows)


@pytest.mark.parametrize("args, words", [
    (["--gamma1", "0"], ["gamma1", "0"]),
    (["--zeta-s", "-1"], ["zeta_s", "-1"]),
    (["--t-end", "0"], ["--t-end", "0"]),
    (["--workers", "0"], ["--workers", "0"]),
])
def test_sweep_rejects_bad_input_naming_it(args, words, capsys):
    sweep = load_example("sweep.py")
    with pytest.raises(SystemExit) as e:
        sweep.main(args + ["--out", "unused"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert all(w in err for w in words), err


# ------------------------------------------------------------------------------------------------
# steer_to_target.py, record_run.py
# ------------------------------------------------------------------------------------------------

def test_steer_to_target_reaches_it_and_records(tmp_path):
    from cellenv.cli.replay import verify
    text = ok(run_example("steer_to_target.py", "--record", tmp_path / "steer", cwd=tmp_path))
    m = re.search(r"reached the target after (\d+) actions, t = ([\d.]+) τ", text)
    assert m, text
    actions = int(m.group(1))
    mcap = tmp_path / "steer" / "steer-seed0-ep00000.mcap"
    assert f"recorded {mcap}" in text and (tmp_path / "steer" / "steer-seed0-ep00000.rrd").is_file()
    traj = load_trajectory(mcap)
    assert len(traj) == actions + 1 and traj.metadata["source"]["kind"] == "env"
    assert all(a is not None and a.shape == (3,) for a in traj.action[1:])
    v = verify(mcap)                                  # the recording re-simulates exactly
    assert v["ok"] and v["max_deviation"] == 0.0 and v["frames_compared"] == len(traj)


def test_steer_to_target_short_episode(tmp_path):
    text = ok(run_example("steer_to_target.py", "--max-actions", 10, "--seed", 3, cwd=tmp_path))
    assert "ran out of time after 10 actions" in text and "seed 3" in text


def test_record_run_reads_back_its_recording(tmp_path):
    out = tmp_path / "rec"
    text = ok(run_example("record_run.py", out, "--t-end", 2, cwd=tmp_path))
    traj = load_trajectory(out / "run.mcap")
    assert (out / "run.rrd").is_file() and len(load_trajectory(out / "run.rrd")) == len(traj)
    assert f"{len(traj)} frames" in text and traj.time[-1] >= 2.0
    m = re.search(r"mean speed ([\d.]+) \(closed form ([\d.]+)\)", text)
    assert m and float(m.group(2)) == pytest.approx(0.16)
    assert abs(float(m.group(1)) / 0.16 - 1) < 0.01          # 642 vertices: -0.76 %
    drift = float(re.search(r"relative volume drift ([\d.eE+-]+)", text).group(1))
    assert 0 <= drift < 1e-4


# ------------------------------------------------------------------------------------------------
# benchmarks: they run and report their numbers (no timing is asserted)
# ------------------------------------------------------------------------------------------------

def _positive(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def test_bench_step_reports_median_per_level(tmp_path):
    res = json.loads(ok(run_example("bench_step.py", "--levels", 2, 3, "--repeats", 3, "--variants", "friction",
                                    "viscous", "--json", cwd=tmp_path)))
    assert set(res["results"]) == {"friction", "viscous"}
    for name, all_rows in res["results"].items():
        for stepper in dict.fromkeys(r.get("stepper", "explicit") for r in all_rows):
            rows = [r for r in all_rows if r.get("stepper", "explicit") == stepper]
            assert [r["n_vertices"] for r in rows] == [162, 642], (name, stepper)
            assert all(_positive(r["median_ms"]) and r["min_ms"] <= r["median_ms"] <= r["p90_ms"] for r in rows)
            assert rows[1]["growth_from_previous"] == pytest.approx(rows[1]["median_ms"] / rows[0]["median_ms"])
    assert all(r["solve_iterations"] >= 1 for r in res["results"]["viscous"])


def test_bench_viscous_mg_compares_the_two_solvers(tmp_path):
    out = ok(run_example("bench_viscous_mg.py", "--levels", 3, "--steps", 2, cwd=tmp_path))
    assert "N=   642" in out and "ssor/mg" in out
    dv = float(out.rsplit("max|dv|/max|v| = ", 1)[1].split()[0])
    assert dv < 1e-8                                         # same velocities within the solve tolerance


def test_bench_semi_implicit_compares_the_two_preconditioners(tmp_path):
    out = ok(run_example("bench_semi_implicit.py", "--levels", 2, "--multiples", 10, "--steps", 4, cwd=tmp_path))
    rows = {line.split()[4]: line for line in out.splitlines() if " 10x " in line}
    assert set(rows) == {"factor", "jacobi"}
    its = {k: int(v.split("CG ")[1].split()[0]) for k, v in rows.items()}
    assert its["factor"] < its["jacobi"]                      # iterations, not timings


def test_bench_env_reports_rates(tmp_path):
    res = json.loads(ok(run_example("bench_env.py", "--steps", 20, "--rounds", 1, "--json", cwd=tmp_path)))
    assert res["n_vertices"] == 642 and res["substeps"] == 4 and res["preset"] == "fast"
    for k in ("solver_env_steps_per_s", "solver_fixed_steps_per_s", "env_steps_per_s", "sync2_env_steps_per_s",
              "async2_env_steps_per_s", "async2_over_sync2"):
        assert _positive(res[k])
    assert res["solver_fixed_env_steps_per_s"] == pytest.approx(res["solver_fixed_steps_per_s"] / 4)
    assert res["env_overhead_fraction"] == pytest.approx(1 - res["env_steps_per_s"] / res["solver_env_steps_per_s"])
    assert res["action_duration"] == pytest.approx(4 * res["dt"])
    assert _positive(res["solver_action_us_q25"]) and _positive(res["env_action_us_q25"])
    assert res["env_overhead_per_action_q25"] == pytest.approx(1 - res["solver_action_us_q25"] / res["env_action_us_q25"])
    try:
        import mujoco  # noqa: F401
    except ImportError:
        assert set(res["mujoco_skipped"]) == {"Ant-v5", "HalfCheetah-v5"}
    else:
        for env_id in ("Ant-v5", "HalfCheetah-v5"):
            assert _positive(res[f"{env_id}_steps_per_s"]) and _positive(res[f"ratio_to_{env_id}"])
        for mode in ("sync", "async"):
            assert _positive(res[f"Ant-v5_{mode}2_env_steps_per_s"]) and _positive(res[f"{mode}2_ratio_to_Ant-v5"])


def test_bench_env_per_action_overhead_ignores_preempted_actions():
    """The per-action overhead compares a low quantile: a few preempted (slow) actions do not move it."""
    per_action_overhead = load_example("bench_env.py").per_action_overhead
    solver, env = [1.0e-3] * 40, [1.25e-3] * 40
    assert per_action_overhead(solver, env) == pytest.approx(0.2)
    assert per_action_overhead(solver + [50e-3] * 3, env) == pytest.approx(0.2)
    assert per_action_overhead(solver, env + [50e-3] * 3) == pytest.approx(0.2)


def test_bench_recording_reports_sizes_and_overheads(tmp_path):
    configs = ["mcap", "mcap+rrd lean", "main thread only"]
    rows = json.loads(ok(run_example("bench_recording.py", "--level", 2, "--steps", 10, "--repeats", 1,
                                     "--configs", *configs, "--json", cwd=tmp_path)))
    assert [r["config"] for r in rows] == configs + ["control: busy neighbour"]
    by = {r["config"]: r for r in rows}
    assert set(by["mcap"]["bytes_per_frame"]) == {"mcap"} and set(by["mcap+rrd lean"]["bytes_per_frame"]) == {"mcap", "rrd"}
    for cfg in ("mcap", "mcap+rrd lean"):
        r = by[cfg]
        assert r["n_vertices"] == 162 and r["frames"] == 200 + 10 + 1         # warm-up + timed + last
        assert all(_positive(b) for b in r["bytes_per_frame"].values())
        assert math.isfinite(r["writer_cpu_ms_per_frame"]) and math.isfinite(r["overhead_percent"])
        assert _positive(r["plain_ms_per_step"]) and _positive(r["recorded_ms_per_step"])
    assert by["main thread only"]["bytes_per_frame"] == {} and by["main thread only"]["writer_cpu_ms_per_frame"] is None


def test_bench_recording_training_records_every_episode(tmp_path):
    pytest.importorskip("stable_baselines3")
    row = json.loads(ok(run_example("bench_recording_training.py", "--timesteps", 256, "--episode-steps", 16,
                                    "--repeats", 1, "--formats", "mcap", "--json", cwd=tmp_path, timeout=600)))
    assert row["timesteps"] == 256 and row["formats"] == ["mcap"]
    assert _positive(row["plain_steps_per_s"]) and _positive(row["recorded_steps_per_s"])
    # episodes cut at 16 actions: PPO's 256 steps (its n_steps) make at least 256 / 16 recorded episodes
    assert row["episodes_recorded"] >= 256 // 16 and row["bytes_per_run"] > 0
    assert math.isclose(row["kept_percent"], 100 * row["recorded_steps_per_s"] / row["plain_steps_per_s"])


def test_bench_remesh_reports_pass_costs(tmp_path):
    rows = json.loads(ok(run_example("bench_remesh.py", "--levels", 2, "--repeats", 2, "--json", cwd=tmp_path)))
    (r,) = rows
    assert r["n_vertices"] == 162
    for k in ("force_ms", "idle_pass_ms", "dynamic_pass_ms", "simulation_remesh_ms", "full_stability_estimate_ms"):
        assert _positive(r[k])
    assert r["ops_per_dynamic_pass"] > 0                        # the sheared mesh does get remeshed
    assert r["idle_in_force_evals"] == pytest.approx(r["idle_pass_ms"] / r["force_ms"])


def test_recording_screenshots_records_all_five_and_reports_the_view(tmp_path):
    # the screenshot step needs Chromium: left out here ("none"), the recordings and the report are not
    text = ok(run_example("recording_screenshots.py", "--out", tmp_path / "png", "--recordings", tmp_path / "rec",
                          "--t-end", 2, "--max-steps", 4, "--screenshot-tool", "none", cwd=tmp_path))
    lines = {l.split(":")[0]: l for l in text.splitlines()}
    assert "colour tension on RdBu_r over [0.6, 1.4]" in lines["main"]
    assert "colour tension on RdBu_r over [0.5, 1.5]" in lines["rl"] and "target shown" in lines["rl"]
    assert "target none" in lines["shape"]                 # the target shape instead (a ghost surface)
    assert "colour regulator on viridis" in lines["selfpol"]
    for name in ("main", "rl", "flow", "shape", "selfpol"):
        assert "['world/cell_frame']" in lines[name]
    for name in ("main", "rl"):
        assert "longest arrow 0.300 R (limit 0.3 R)" in lines[name]
    assert "screenshots skipped" in text and not (tmp_path / "png").exists() and not (tmp_path / "docs").exists()
    assert not (tmp_path / "runs").exists()                # nothing under the working folder's runs/ either


def test_readme_figure_is_rendered_from_a_real_episode(tmp_path):
    """The README picture: three frames and the distance curve of a scripted episode that arrives."""
    mod = load_example("readme_figure.py")
    frames, t, d, reached = mod.run_episode(seed=0, size=96)
    assert reached and d[-1] < 1.0 and d[0] > 8.0
    assert len(frames) == 3 and all(f.shape == (96, 96, 3) and f.dtype == np.uint8 for f in frames)
    assert not np.array_equal(frames[0], frames[2])          # the cell moved and turned blue at the front
    out = mod.make_figure(str(tmp_path / "fig.png"))
    assert Path(out).read_bytes()[:8] == PNG_MAGIC


def test_self_polarization_figure_from_a_short_run(tmp_path):
    """The README's self-polarized cell, with a small budget: the script runs, writes a PNG and
    reports a speed, a direction and the range of c."""
    out = ok(run_example("self_polarization.py", "--t-end", "20", "--size", "64", "--out", tmp_path / "sp.png",
                         cwd=tmp_path))
    assert (tmp_path / "sp.png").read_bytes()[:8] == PNG_MAGIC
    m = re.search(r"speed ([0-9.]+) l/τ.*c in \[([0-9.]+), ([0-9.]+)\]", out)
    assert m and float(m.group(2)) < 1.0 < float(m.group(3))
