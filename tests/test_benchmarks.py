"""The benchmark harness runs end to end on a tiny budget (ours always; the SB3 peer where the bench extra is
installed), writes its JSON and prints the RL-Zoo-style table."""
import importlib.util
import json
import os
import re
import subprocess
import sys

import pytest

from conftest import ROOT, install_hint

SB3 = pytest.mark.skipif(importlib.util.find_spec("stable_baselines3") is None,
                         reason=install_hint("stable_baselines3", "bench"))


def harness(tmp_path, *args):
    out = tmp_path / "results.json"
    cmd = [sys.executable, "-m", "benchmarks.run", "--json", str(out), "--plots", str(tmp_path / "plots"), *args]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout, json.loads(out.read_text())


def test_harness_ours_only(tmp_path):
    stdout, results = harness(tmp_path, "--suite", "quick", "--cells", "reinforce/CartPole-v1", "--frames", "8000")
    (r,) = results
    assert r["implementation"] == "pg_torchrl" and r["frames"] == 8000 and r["fps"] > 0 and r["peak_rss_mb"] > 0
    assert [c[0] for c in r["curve"]] == [8000]  # one evaluation every 8000 steps
    assert "| reinforce | CartPole-v1 | pg_torchrl | CartPoleVectorEnv (numpy) |" in stdout
    assert (tmp_path / "plots" / "reinforce_CartPole-v1.png").is_file()


@SB3
def test_harness_with_the_sb3_peer(tmp_path):
    stdout, results = harness(tmp_path, "--suite", "quick", "--cells", "a2c/CartPole-v1", "--frames", "10000",
                              "--peers", "sb3")
    assert [r["implementation"] for r in results] == ["pg_torchrl", "Stable-Baselines3 2.9"]
    assert all(r["frames"] == 10000 and len(r["curve"]) == 1 for r in results)
    assert "| a2c | CartPole-v1 | Stable-Baselines3 2.9 | DummyVecEnv |" in stdout


@SB3
def test_jobs_2_runs_ours_and_the_peer_side_by_side(tmp_path):
    stdout, results = harness(tmp_path, "--suite", "quick", "--cells", "a2c/CartPole-v1", "--frames", "2000",
                              "--peers", "sb3", "--jobs", "2")
    assert [r["implementation"] for r in results] == ["pg_torchrl", "Stable-Baselines3 2.9"]  # in runner order
    assert all(r["frames"] == 2000 and r["fps"] > 0 for r in results)
    assert re.search(r"a2c/CartPole-v1 seed 0: 2 runs side by side \(cores \d+, \d+\)", stdout)


def test_a_cell_without_the_suites_budget_is_refused(tmp_path):
    """In this process (the refusal comes before any run): ``main`` raises the SystemExit that prints it and exits
    with code 1; SIGTERM's handler, which ``main`` sets first, is put back."""
    import signal

    from benchmarks import run

    previous = signal.getsignal(signal.SIGTERM)
    try:
        with pytest.raises(SystemExit) as exit_:
            run.main(["--suite", "full", "--cells", "ppo/Hopper-v5", "--json", str(tmp_path / "r.json")])
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert isinstance(exit_.value.code, str) and "have no --suite full budget" in exit_.value.code  # exit code 1
    assert not (tmp_path / "r.json").exists()


def test_resume_keeps_saved_runs_and_fills_in_the_missing_ones(tmp_path):
    args = ("--suite", "quick", "--cells", "reinforce/CartPole-v1", "--frames", "8000")
    _, first = harness(tmp_path, *args, "--seeds", "0")
    stdout, both = harness(tmp_path, *args, "--seeds", "0", "1", "--resume")
    assert "resuming: 1 runs kept" in stdout
    assert [r["seed"] for r in both] == [0, 1]
    assert both[0] == first[0]  # kept as saved, not rerun (a rerun's timings would differ)


def test_profile_overhead_prints_both_rows_with_their_ratios():
    proc = subprocess.run([sys.executable, "-m", "benchmarks.breakdown", "overhead", "--rounds", "1"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = {line.split("|")[1].strip(): line for line in proc.stdout.splitlines() if line.startswith("| ")}
    for name in ("collector step (8 envs)", "PPO minibatch step (256)"):
        ours, plain, ratio = (float(x.strip().rstrip("×")) for x in rows[name].split("|")[2:5])
        # printed: ms to 3 decimals, the ratio to 2; the tolerance covers both roundings
        assert ours > 0 and plain > 0 and abs(ratio - ours / plain) < 0.005 + ratio * (5e-4 / ours + 5e-4 / plain)


def test_direct_calls_part_times_both_paths_and_puts_the_stock_calls_back(capsys):
    """In this process, one round on CartPole: a row with both timings and their ratio, and afterwards the direct
    calls are the ones in place again."""
    from benchmarks.fast_paths import part_direct_calls
    from pg_torchrl import models
    from pg_torchrl.objectives import terms
    from pg_torchrl.value import _base

    before = (models.PolicyActor.get_dist, _base.module_output, terms.module_output)
    part_direct_calls(1, configs=("a2c_cartpole.yaml",))
    (row,) = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| a2c_cartpole.yaml")]
    stock, direct, ratio, two, one, group_ratio = (float(x.strip().rstrip("×")) for x in row.split("|")[3:9])
    assert min(stock, direct, two, one) > 0
    assert abs(ratio - direct / stock) < 0.01 and abs(group_ratio - one / two) < 0.02
    assert (models.PolicyActor.get_dist, _base.module_output, terms.module_output) == before


def test_collector_parts_times_the_policy_and_the_env_where_the_collector_calls_them(capsys):
    """One round on Pendulum (a SyncVectorEnv of one): every part timed (the instance-level wrappers were
    called), gymnasium's step inside the env's, the ratio of the totals as printed."""
    from benchmarks.fast_paths import part_collector_parts

    part_collector_parts(1, env_id="Pendulum-v1", batch=64, batches=1)
    rows = {line.split("|")[1].strip(): line.split("|")[2:4] for line in capsys.readouterr().out.splitlines()
            if line.startswith("| ") and not line.startswith("| part")}
    ours = {name: float(cells[0]) for name, cells in rows.items()}
    plain = {name: float(cells[1].split("(")[0]) for name, cells in rows.items() if cells[1].strip()}
    assert ours["policy"] > 0 and ours["of it, gymnasium's step of the sub-env"] > 0 and plain["policy"] > 0
    assert ours["of it, gymnasium's step of the sub-env"] < ours["env step (and reset)"] < ours["total"]
    ratio = float(rows["total"][1].split("(")[1].rstrip(") ×"))
    assert abs(ratio - ours["total"] / plain["total"]) < 0.01 + ratio * (0.5 / ours["total"] + 0.5 / plain["total"])


def test_profile_rejects_an_unknown_part(capsys):
    from benchmarks import breakdown

    with pytest.raises(SystemExit) as exit_:  # argparse's usage error, in this process: no interpreter to start
        breakdown.main(["nope"])
    assert exit_.value.code == 2 and "unknown parts ['nope']" in capsys.readouterr().err


def test_ratios_table_medians_and_verdicts():
    from benchmarks.run import Result, ratios

    def r(impl, seed, fps, steps):
        return Result("a2c/CartPole-v1", impl, "x", seed, 1000, fps, fps, 1.0, steps, None if steps is None else 1.0,
                      100.0 + seed, 0.0, 1.0)

    results = [r("pg_torchrl", 0, 300.0, 10), r("pg_torchrl", 1, 100.0, None), r("pg_torchrl", 2, 200.0, 30),
               r("Stable-Baselines3 2.9", 0, 100.0, 20), r("Stable-Baselines3 2.9", 1, 100.0, 20),
               r("Stable-Baselines3 2.9", 2, 100.0, None)]
    (row,) = [line for line in ratios(results).splitlines() if line.startswith("| a2c")]
    # frames/s 200 / 100; steps: ours median of (10, 30, ∞) = 30 > SB3's median of (20, 20, ∞) = 20
    assert "| 2.00× (≥ 1.5×: met) |" in row
    assert "30 (2/3) vs 20 (2/3) — missed" in row and "101.0 vs 101.0" in row
    # the 1M suite: no speed verdict on its wall-time frames/s; the final return against the peer's mean
    mujoco = [Result("ppo/Hopper-v5", impl, "x", seed, 1000, 100.0, 100.0, 1.0, None, None, final, 0.0, 1.0)
              for impl, seed, final in [("pg_torchrl", 0, 900.0), ("pg_torchrl", 1, 1200.0),
                                        ("Stable-Baselines3 2.9", 0, 1000.0)]]
    (row,) = [line for line in ratios(mujoco, "mujoco").splitlines() if line.startswith("| ppo")]
    assert "| 1.00× |" in row and "1050.0 vs 1000.0 (2 vs 1; met)" in row
    (row,) = [line for line in ratios(mujoco[::2], "mujoco").splitlines() if line.startswith("| ppo")]
    assert "900.0 vs 1000.0 (1 vs 1; missed)" in row


def test_every_budget_is_whole_batches_on_both_sides():
    """Ours trains whole collector batches and SB3 whole rollouts (it finishes the one it is in): a budget
    that is not a multiple of both would time unequal amounts of work. Evaluations fall on batch ends."""
    from benchmarks.run import CELLS

    from pg_torchrl.app.config import load_config

    sb3_default_n_steps = {"ppo": 2048, "a2c": 5, "trpo": 2048}
    mujoco = importlib.util.find_spec("mujoco") is not None
    for cell in CELLS:
        if "mujoco" in cell.frames and not mujoco:  # their configs name MuJoCo envs: the mujoco extra
            continue
        fpb = load_config(ROOT / "configs" / cell.config).collector.frames_per_batch
        assert cell.eval_every % fpb == 0, cell.name
        rollout = None if cell.sb3 is None else \
            cell.sb3["n_envs"] * cell.sb3.get("n_steps", sb3_default_n_steps[cell.algorithm])
        for suite, frames in cell.frames.items():
            assert frames % fpb == 0, (cell.name, suite, frames, fpb)
            assert rollout is None or frames % rollout == 0, (cell.name, suite, frames, rollout)


def test_a_failing_run_is_reported_and_the_suite_goes_on(tmp_path):
    out = tmp_path / "results.json"
    # seed -1 is refused by the config: that run fails first, the seed-0 run after it still runs and is saved
    args = ["--suite", "quick", "--cells", "a2c/CartPole-v1", "--seeds", "-1", "0", "--frames", "400",
            "--peers", "torchrl_native", "--json", str(out), "--plots", str(tmp_path / "plots")]
    proc = subprocess.run([sys.executable, "-m", "benchmarks.run", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 1
    assert "1 run(s) failed" in proc.stderr and "a2c/CartPole-v1 pg_torchrl seed -1 failed" in proc.stderr
    saved = [(r["cell"], r["implementation"], r["seed"]) for r in json.loads(out.read_text())]
    assert saved == [("a2c/CartPole-v1", "pg_torchrl", 0)]


def test_update_doc_replaces_only_the_suites_block(tmp_path):
    from benchmarks.run import update_doc

    doc = tmp_path / "b.md"
    doc.write_text("intro\n<!-- benchmarks.run full start -->\nold table\n<!-- benchmarks.run full end -->\nafter\n")
    update_doc(doc, "full", "| new |")
    assert doc.read_text() == ("intro\n<!-- benchmarks.run full start -->\n| new |\n<!-- benchmarks.run full end -->"
                               "\nafter\n")
    with pytest.raises(SystemExit, match="needs exactly one"):
        update_doc(doc, "quick", "| new |")


def test_only_the_whole_full_suite_publishes_to_the_docs():
    from argparse import Namespace

    from benchmarks.run import publishes

    def args(suite, cells, seeds, frames):
        return Namespace(suite=suite, cells=cells, seeds=seeds, frames=frames)

    assert publishes(args("full", None, None, None))
    assert not publishes(args("quick", None, None, None))
    assert not publishes(args("full", ["ppo/CartPole-v1"], None, None))
    assert not publishes(args("full", None, [0], None)) and not publishes(args("full", None, None, 1000))


def test_ablation_runs_both_arms_on_the_same_seeds_and_resumes(tmp_path):
    out = tmp_path / "ablation.json"
    cmd = [sys.executable, "-m", "benchmarks.ablate", "reinforce/CartPole-v1", "--without", "optim.lr=1e-4",
           "--seeds", "0", "--frames", "8000", "--json", str(out)]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    saved = json.loads(out.read_text())
    assert [(r["arm"], r["seed"]) for r in saved] == [("with", 0), ("without", 0)]
    assert saved[0]["result"]["final_mean"] != saved[1]["result"]["final_mean"]  # the override took effect
    assert "| without: `optim.lr=1e-4` | [0] |" in proc.stdout
    again = subprocess.run([*cmd, "--resume"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and "seed 0 with" not in again.stdout  # nothing rerun
    assert json.loads(out.read_text()) == saved


def test_a_terminated_harness_leaves_no_run_behind(tmp_path):
    import os
    import signal
    import time

    def children(pid):
        kids = []
        for entry in filter(str.isdigit, os.listdir("/proc")):
            try:
                with open(f"/proc/{entry}/stat") as f, open(f"/proc/{entry}/cmdline") as g:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid and "--job" in g.read():  # a run
                        kids.append(int(entry))
            except OSError:  # gone meanwhile
                pass
        return kids

    cmd = [sys.executable, "-m", "benchmarks.run", "--json", str(tmp_path / "r.json"), "--suite", "quick",
           "--cells", "reinforce/CartPole-v1", "--frames", "2000000"]
    harness = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not (kids := children(harness.pid)) and time.time() < deadline:
        time.sleep(0.2)
    assert kids, "the harness never started a run"
    time.sleep(8)  # the run is past its imports (and their warnings), training silently
    harness.send_signal(signal.SIGTERM)
    assert harness.wait(timeout=60) != 0
    time.sleep(0.5)
    alive = []
    for k in kids:
        try:
            with open(f"/proc/{k}/stat") as f:
                alive += [k] if f.read().rsplit(")", 1)[1].split()[0] != "Z" else []
        except OSError:
            pass
    assert not alive, f"runs left behind: {alive}"


def test_scaling_plan_and_table():
    """benchmarks.scaling: which runs a plan holds (no SubprocVecEnv past 64 envs, workers dividing the envs)
    and the table of medians over rounds with the ours / SB3 ratio."""
    import json

    from benchmarks import scaling

    specs = scaling.plan([8, 1024], [1, 3], mujoco=False)
    assert {"kind": "ours", "env_id": "CartPole-v1", "num_envs": 1024, "workers": 3} not in specs
    assert [s["vec"] for s in specs if s["kind"] == "sb3" and s["num_envs"] == 1024] == ["dummy"]
    assert sum(s["kind"] == "sb3" and s["num_envs"] == 8 for s in specs) == 2
    results = {}
    for r, (ours, sb3) in enumerate([(3000.0, 2000.0), (9000.0, 1000.0), (4000.0, 6000.0)]):
        results[scaling._key({"kind": "ours", "env_id": "CartPole-v1", "num_envs": 8, "workers": 1}, r)] = {"fps": ours}
        results[scaling._key({"kind": "sb3", "env_id": "CartPole-v1", "num_envs": 8, "vec": "dummy"}, r)] = {"fps": sb3}
    table = scaling.markdown(results)
    assert "median of 3 rounds" in table
    assert "| 8 | 4,000 | 2,000 | 2.00× |" in table
    assert json.loads(scaling._key({"a": 1}, 2)) == {"a": 1, "round": 2}


def test_resume_continues_a_run_killed_halfway_from_its_own_save(tmp_path):
    """A long run saves into its own directory; a harness stopped mid-run and started again with --resume
    continues that run from its save, and (ours: the trainer's exact resume) ends where an uninterrupted run
    ends."""
    import signal
    import time

    args = ["--suite", "quick", "--cells", "reinforce/CartPole-v1", "--frames", "24000", "--save-every", "8000"]
    out = tmp_path / "killed.json"
    save = tmp_path / "killed_runs" / "reinforce_CartPole-v1" / "pg_torchrl_s0_24000" / "checkpoint.pt"
    first = subprocess.Popen([sys.executable, "-m", "benchmarks.run", "--json", str(out), *args], cwd=ROOT,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while not save.is_file() and first.poll() is None and time.time() < deadline:
        time.sleep(0.2)
    first.send_signal(signal.SIGTERM)
    first.wait(timeout=60)
    assert save.is_file() and not out.exists(), "the run should have been stopped after its first save"
    stdout, (resumed,) = _harness_at(out, *args, "--resume")
    assert "continuing reinforce/CartPole-v1 pg_torchrl seed 0 from its save" in stdout
    _, (whole,) = _harness_at(tmp_path / "whole.json", *args)
    assert resumed["frames"] == whole["frames"] == 24000 and whole["resumed_at"] == []
    assert len(resumed["resumed_at"]) == 1 and 0 < resumed["resumed_at"][0] < 24000  # continued, not rerun
    assert resumed["curve"] == whole["curve"] and resumed["final_mean"] == whole["final_mean"]


def test_a_run_killed_before_its_first_save_starts_again_in_its_directory(tmp_path):
    """The run's directory holds the config and the lock of a run killed before its first checkpoint: --resume
    starts the run again there instead of refusing the directory."""
    from benchmarks.run import CELLS_BY_NAME, run_ours

    run_dir = tmp_path / "a2c_CartPole-v1" / "pg_torchrl_s0_2000"
    run_dir.mkdir(parents=True)
    (run_dir / "config.yaml").write_text("algorithm: a2c\n")
    (run_dir / ".lock").write_text("12345")
    result = run_ours(CELLS_BY_NAME["a2c/CartPole-v1"], 2000, 0, run_dir=str(run_dir))
    assert result.frames == 2000 and result.resumed_at == [] and (run_dir / "checkpoint.pt").is_file()
    assert (run_dir / "config.yaml").read_text() != "algorithm: a2c\n"


def _harness_at(out, *args):
    cmd = [sys.executable, "-m", "benchmarks.run", "--json", str(out), "--plots", str(out.parent / "plots"), *args]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout, json.loads(out.read_text())


def test_the_speed_suite_covers_every_cartpole_and_mujoco_cell_in_alternating_rounds():
    from benchmarks.run import CELLS_BY_NAME, SPEED_TARGETS, SUITES, runners_of

    cells = SUITES["speed"]["cells"]
    assert {c for c in CELLS_BY_NAME if c.endswith("CartPole-v1")} <= set(cells)
    assert {f"{a}/{e}-v5" for a in ("ppo", "trpo", "a2c") for e in ("Hopper", "HalfCheetah", "Walker2d")} <= set(cells)
    assert len(SUITES["speed"]["seeds"]) >= 2
    assert all(SPEED_TARGETS[c] == 1.2 for c in cells if "-v5" in c)
    ppo = CELLS_BY_NAME["ppo/CartPole-v1"]
    assert runners_of(ppo, ["sb3", "torchrl_native"], 0) == ["pg_torchrl", "sb3", "torchrl_native"]
    assert runners_of(ppo, ["sb3", "torchrl_native"], 1) == ["torchrl_native", "sb3", "pg_torchrl"]
    assert runners_of(CELLS_BY_NAME["reinforce/CartPole-v1"], ["sb3"], 1) == ["pg_torchrl"]


MUJOCO = pytest.mark.skipif(importlib.util.find_spec("mujoco") is None, reason=install_hint("mujoco", "mujoco"))


@MUJOCO
@pytest.mark.parametrize("rule", ["step", "policy", "all"])
def test_obs_counts_shadow_holds_the_rows_the_runs_statistics_count(tmp_path, rule):
    """The shadow's rows of the run's own rule are the rows its statistics merged: the same count and moments."""
    import numpy as np
    import torch

    from benchmarks.obs_counts import Shadow
    from pg_torchrl.app.config import load_config
    from pg_torchrl.app.trainer import Trainer

    cfg = load_config(ROOT / "configs" / "trpo_hopper.yaml", [
        f"env.obs_norm_counts={rule}", "collector.total_frames=4096", f"logger.run_dir={tmp_path}",
        "logger.backend=none", "logger.progress=false", "eval.interval=0", "eval.episodes=1"])
    trainer = Trainer(cfg)
    shadow = Shadow(trainer.vector_env)
    trainer.train()
    x, norm = shadow.counted(rule), trainer.parts.obs_norm
    assert shadow.episodes() > 20  # Hopper falls early on
    assert float(norm.count) == pytest.approx(len(x) + 1e-4, rel=1e-12)
    torch.testing.assert_close(norm.mean, torch.from_numpy(x.mean(0) * len(x) / (len(x) + 1e-4)), rtol=1e-6,
                               atol=1e-6)
    assert len({len(shadow.counted(r)) for r in ("step", "policy", "all")}) == 3


def test_obs_counts_main_prints_the_quarters_and_the_ratios(tmp_path, capsys):
    from benchmarks.obs_counts import main

    pytest.importorskip("mujoco", reason=install_hint("mujoco", "mujoco"))
    main([str(ROOT / "configs" / "trpo_hopper.yaml"), "--frames", "8192", "--run-dir", str(tmp_path)])
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if re.match(r"\| \d+ \| \d+ \|", line)]
    assert [int(r.split("|")[1]) for r in rows] == [2048, 4096, 6144, 8192]
    assert all(r.split("|")[4].strip() == "0.0000, 0.0000" for r in rows)  # policy against itself
    assert "rows counted: {'step': 8192, 'policy': 8194," in out and "its rule: policy" in out


def test_diagnose_summary_reads_the_runs_logs(tmp_path):
    """σ̄ from the logged Gaussian entropy, the logged diagnostics averaged by thirds of the run, the
    evaluation curve as logged."""
    import math

    from benchmarks.diagnose import summary

    run = tmp_path / "arm_s0"
    scalars = run / "logs" / "scalars"
    (scalars / "train").mkdir(parents=True)
    (scalars / "eval").mkdir()
    d, sigma = 3, 0.25
    entropy = d * (0.5 * math.log(2 * math.pi * math.e) + math.log(sigma))
    (scalars / "train" / "entropy.csv").write_text("".join(f"{s},{entropy}\n" for s in (100, 200, 300)))
    (scalars / "train" / "kl_approx.csv").write_text("100,0.01\n200,0.02\n250,0.04\n300,0.05\n")
    (scalars / "eval" / "episode_return.csv").write_text("150,10.0\n300,985.5\n")
    row = summary({"arm, 0": run}, frames=300, action_dim=d).splitlines()[-1].split(" | ")
    assert row[1] == "10, 986 (every 150)" and row[2] == "985.5"
    assert row[3] == "0.250 / 0.250 / 0.250"
    assert row[4] == "0.0100 / 0.0200 / 0.0450"  # (0, 100], (100, 200], (200, 300]: the last averages two
    assert row[5] == "– / – / –"  # nothing logged


def test_diagnose_summary_reads_trpo_and_the_peers_logs_a_continued_part_replacing_the_earlier_rows(tmp_path):
    """TRPO's columns: our KL per action dim (the logged KL over d) against sb3-contrib's own per-dim figure;
    the peer's σ̄ from its log-std, its curve from the harness's result; a continued SB3 log replaces the
    killed part's rows from its first step on."""
    import json

    from benchmarks.diagnose import summary

    ours, peer = tmp_path / "config_s0", tmp_path / "sb3_s0"
    scalars = ours / "logs" / "scalars"
    (scalars / "trpo").mkdir(parents=True)
    (scalars / "trpo" / "kl.csv").write_text("100,0.03\n200,0.06\n300,0.0\n")
    (scalars / "trpo" / "accepted.csv").write_text("100,1\n200,1\n300,0\n")
    (peer / "logs").mkdir(parents=True)
    head = "time/total_timesteps,train/kl_divergence_loss,train/is_line_search_success,diag/sigma\n"
    (peer / "logs" / "progress_0.csv").write_text(head + "100,0.01,1.0,1.0\n200,0.5,0.0,9.0\n")  # killed after 200
    (peer / "logs" / "progress.csv").write_text(head + "200,0.02,1.0,0.5\n300,,,0.25\n")  # continued from 100
    (peer / "result.json").write_text(json.dumps({"curve": [[150, 12.0]], "frames": 300, "final_mean": 3400.25}))
    rows = summary({"config, 0": ours, "sb3, 0": peer}, frames=300, action_dim=3, algorithm="trpo").splitlines()
    assert "KL per action dim by thirds" in rows[0] and "accepted by thirds" in rows[0]
    mine, theirs = (r.split(" | ") for r in rows[2:])
    assert mine[4:6] == ["0.0100 / 0.0200 / 0.0000", "1.000 / 1.000 / 0.000"]
    assert theirs[1:4] == ["12, 3400 (every 150)", "3400.2", "1.000 / 0.500 / 0.250"]
    assert theirs[4:6] == ["0.0100 / 0.0200 / –", "1.000 / 1.000 / –"]


def test_diagnose_runs_the_configs_peer_cell_and_keeps_each_starts_log(tmp_path):
    import json

    from benchmarks.diagnose import _peer_command, _series

    run = tmp_path / "sb3_s1"
    (run / "logs").mkdir(parents=True)
    head = "time/total_timesteps,diag/sigma\n"
    for k, rows in enumerate(["100,1.0\n200,0.9\n", "200,0.8\n"]):  # a start, killed; a second, killed
        (run / "logs" / "progress.csv").write_text(head + rows)
        cmd = _peer_command(ROOT / "configs" / "trpo_hopper.yaml", 1, 4096, run)
        assert sorted(p.name for p in (run / "logs").iterdir()) == [f"progress_{i}.csv" for i in range(k + 1)]
    spec = json.loads(cmd[-1])
    assert cmd[1:4] == ["-m", "benchmarks.run", "--job"]
    assert (spec["cell"], spec["runner"], spec["seed"], spec["frames"]) == ("trpo/Hopper-v5", "sb3", 1, 4096)
    assert spec["run_dir"] == str(run) and spec["log_dir"] == str(run / "logs")
    (run / "logs" / "progress.csv").write_text(head + "300,0.7\n")  # the third start's
    assert _series(run, "diag/sigma") == [(100, 1.0), (200, 0.8), (300, 0.7)]
    with pytest.raises(SystemExit, match="no benchmarks.run cell runs ppo_hopper_cleanrl.yaml with a peer"):
        _peer_command(ROOT / "configs" / "ppo_hopper_cleanrl.yaml", 0, 4096, run)
    from benchmarks.diagnose import main

    with pytest.raises(SystemExit, match="--arm sb3: the name of the peer's arm"):  # before any run starts
        main([str(ROOT / "configs" / "trpo_cartpole.yaml"), "--frames", "1024", "--arm", "sb3=", "--out",
              str(tmp_path / "refused")])
    assert not (tmp_path / "refused").exists()


def test_the_harness_peer_logs_sb3s_records_and_its_sigma_without_changing_the_run(tmp_path):
    pytest.importorskip("sb3_contrib")
    pytest.importorskip("mujoco")
    import csv

    from benchmarks.run import CELLS_BY_NAME, run_sb3

    cell = CELLS_BY_NAME["trpo/Hopper-v5"]
    logged = run_sb3(cell, 4096, 0, log_dir=str(tmp_path))
    with (tmp_path / "progress.csv").open() as f:
        first, second = list(csv.DictReader(f))
    assert float(first["diag/sigma"]) == 1.0  # log_std_init 0, as the first rollout starts
    assert float(second["diag/sigma"]) != 1.0  # moved by the first update, whose records SB3 writes in this row
    assert [float(r["time/total_timesteps"]) for r in (first, second)] == [2048, 4096]
    assert not first.get("train/kl_divergence_loss") and 0 <= float(second["train/kl_divergence_loss"]) < 0.01
    assert run_sb3(cell, 4096, 0).final_mean == logged.final_mean


def test_the_queue_order_runs_ours_on_every_seed_and_the_peers_on_the_first_before_the_peers_later_seeds():
    from benchmarks.run import CELLS_BY_NAME, Run, queue_order, runners_of

    cells = [CELLS_BY_NAME["ppo/Hopper-v5"], CELLS_BY_NAME["trpo/Hopper-v5"]]
    runs = [Run(c, runner, seed, 1) for i, seed in enumerate([0, 1, 2]) for c in cells
            for runner in runners_of(c, ["sb3"], i)]
    order = [(r.cell.algorithm, r.runner, r.seed) for r in queue_order(runs, 0)]
    assert order == [("ppo", "pg_torchrl", 0), ("ppo", "sb3", 0), ("trpo", "pg_torchrl", 0), ("trpo", "sb3", 0),
                     ("ppo", "pg_torchrl", 1), ("trpo", "pg_torchrl", 1), ("ppo", "pg_torchrl", 2),
                     ("trpo", "pg_torchrl", 2), ("ppo", "sb3", 1), ("trpo", "sb3", 1), ("ppo", "sb3", 2),
                     ("trpo", "sb3", 2)]


def test_the_queue_gives_a_free_core_the_next_run_at_once_and_goes_on_past_a_failure(monkeypatch):
    """Fake runs (a sleep, then a RESULT line or exit 1): with 2 jobs, the short run's core takes the third run while
    the long one still runs, so the third finishes first of the two; the failed run is a RuntimeError."""
    from dataclasses import asdict

    from benchmarks import run

    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("needs 2 CPUs")
    cell = run.CELLS_BY_NAME["reinforce/CartPole-v1"]
    plan = {0: (4.0, 0), 1: (0.2, 0), 2: (0.2, 1), 3: (0.2, 0)}  # seed -> (seconds, exit code)
    starts = []

    def fake_start(cell, runner, frames, seed, *, cpu, run_dir, save_every, **popen):
        starts.append((seed, cpu))
        seconds, code = plan[seed]
        result = json.dumps(asdict(run.Result(cell.name, "pg_torchrl", "fake", seed, frames, 1.0, 1.0, 1.0, None,
                                              None, float(seed), 0.0, 1.0)))
        script = f"import sys, time; time.sleep({seconds}); print({'RESULT ' + result!r}); sys.exit({code})"
        return subprocess.Popen([sys.executable, "-c", script], text=True, **popen)

    monkeypatch.setattr(run, "_start", fake_start)
    runs = [run.Run(cell, "pg_torchrl", seed, 10) for seed in plan]
    finished = [(r.seed, out) for r, out in run.run_queue(runs, jobs=2, poll_s=0.05)]
    assert [seed for seed, _ in finished] == [1, 2, 3, 0]  # the long run (seed 0) held one core throughout
    assert len({cpu for seed, cpu in starts}) == 2 and starts[0][1] != starts[1][1]
    assert isinstance(finished[1][1], RuntimeError) and "seed 2 failed (exit 1)" in str(finished[1][1])
    assert [out.final_mean for seed, out in finished if seed != 2] == [1.0, 3.0, 0.0]


def test_a_queued_suite_runs_and_resumes(tmp_path):
    args = ("--suite", "quick", "--cells", "reinforce/CartPole-v1", "--frames", "4000", "--schedule", "queue",
            "--jobs", "2")
    stdout, results = harness(tmp_path, *args, "--seeds", "0", "1")
    assert "queue: 2 runs, 2 at a time" in stdout
    assert sorted(r["seed"] for r in results) == [0, 1] and all(r["frames"] == 4000 for r in results)
    stdout, again = harness(tmp_path, *args, "--seeds", "0", "1", "2", "--resume")
    assert "queue: 1 runs" in stdout and sorted(r["seed"] for r in again) == [0, 1, 2]
    assert again[:2] == results  # kept as saved


def test_the_mujoco_suites_records_are_committed_in_docs_and_its_saves_stay_under_runs(tmp_path, monkeypatch):
    """``--suite mujoco`` keeps its finished runs in docs/results/mujoco.json (committed as they finish) and each
    run's saves and the curves under runs/: nothing but the records goes into docs/, and a committed JSON is not
    overwritten without --resume. ``--runners sb3`` runs the peer's side only."""
    from dataclasses import asdict

    from benchmarks import run

    monkeypatch.setattr(run, "ROOT", tmp_path)
    monkeypatch.setattr(run, "RESULTS", tmp_path / "docs" / "results")
    started = []

    def fake_start(cell, runner, frames, seed, *, cpu, run_dir, save_every, **popen):
        started.append((cell.name, runner, seed, run_dir))
        (run_dir / "checkpoint.pt").parent.mkdir(parents=True, exist_ok=True)
        (run_dir / "checkpoint.pt").write_bytes(b"save")
        result = json.dumps(asdict(run.Result(cell.name, run.implementation(cell, runner), "fake", seed, frames,
                                              1.0, 1.0, 1.0, None, None, 5.0, 0.0, 1.0, curve=[(frames, 5.0, 1.0)])))
        return subprocess.Popen([sys.executable, "-c", f"print({'RESULT ' + result!r})"], text=True, **popen)

    monkeypatch.setattr(run, "_start", fake_start)
    args = ["--suite", "mujoco", "--cells", "trpo/Hopper-v5", "--seeds", "0", "--runners", "sb3"]
    run.main(args)
    records = json.loads((tmp_path / "docs" / "results" / "mujoco.json").read_text())
    assert [(r["cell"], r["seed"]) for r in records] == [("trpo/Hopper-v5", 0)]
    assert [(name, runner) for name, runner, _, _ in started] == [("trpo/Hopper-v5", "sb3")]
    assert started[0][3].is_relative_to(tmp_path / "runs" / "benchmarks" / "mujoco_runs")
    assert sorted(p.relative_to(tmp_path).as_posix() for p in (tmp_path / "docs").rglob("*") if p.is_file()) \
        == ["docs/results/mujoco.json"]
    with pytest.raises(SystemExit, match="holds 1 finished runs.*--resume"):
        run.main(args)
    run.main(args[:-2] + ["--resume"])  # both sides now: ours runs, the peer's record is kept
    assert [runner for _, runner, _, _ in started] == ["sb3", "pg_torchrl"]
    assert len(json.loads((tmp_path / "docs" / "results" / "mujoco.json").read_text())) == 2


@pytest.mark.parametrize("schedule", ["queue", "paired"])
def test_commit_commits_the_records_alone_after_every_run(tmp_path, monkeypatch, capsys, schedule):
    """``--commit``: each finished run's record is committed at once (the JSON alone, whatever else is staged),
    the message naming the run; outside a repository the suite goes on and says why."""
    from dataclasses import asdict

    from benchmarks import run

    monkeypatch.setattr(run, "ROOT", tmp_path)
    monkeypatch.setattr(run, "RESULTS", tmp_path / "docs" / "results")

    def fake_start(cell, runner, frames, seed, *, cpu, run_dir, save_every, **popen):
        result = json.dumps(asdict(run.Result(cell.name, run.implementation(cell, runner), "fake", seed, frames,
                                              1.0, 1.0, 1.0, None, None, 5.0 + seed, 0.0, 1.0)))
        return subprocess.Popen([sys.executable, "-c", f"print({'RESULT ' + result!r})"], text=True, **popen)

    monkeypatch.setattr(run, "_start", fake_start)
    args = ["--suite", "mujoco", "--cells", "trpo/Hopper-v5", "--runners", "pg_torchrl", "--commit",
            "--schedule", schedule, "--seeds"]
    run.main(args + ["0", "1"])  # not a repository: the records are written all the same
    assert len(json.loads((tmp_path / "docs" / "results" / "mujoco.json").read_text())) == 2
    assert capsys.readouterr().err.count("--commit: could not commit") == 2
    git = ["git", "-C", str(tmp_path)]
    for cmd in (["init", "-q"], ["config", "user.email", "t@t"], ["config", "user.name", "t"]):
        subprocess.run(git + cmd, check=True)
    (tmp_path / "other.txt").write_text("staged, not committed\n")
    subprocess.run(git + ["add", "other.txt"], check=True)
    run.main(args + ["0", "1", "2", "--resume"])
    log = subprocess.run(git + ["log", "--format=%s", "--name-only"], capture_output=True, text=True).stdout
    assert log.splitlines()[0] == "mujoco.json: trpo/Hopper-v5 pg_torchrl seed 2, final 7.0 (3 runs)"
    assert "other.txt" not in log and "docs/results/mujoco.json" in log
    assert subprocess.run(git + ["diff", "--quiet", "HEAD", "--", "docs/results/mujoco.json"]).returncode == 0
