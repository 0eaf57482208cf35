"""Iterative learning control (dsa_mj/learn, ``dsa-mj learn``): the law against closed forms (the
error shrinks by 1 - gamma s / (s + 1) a trial on an exact model; trial-varying noise settles at
2 sigma^2 / (2 - gamma)), the convergence check refusing a model its responses contradict, and the
command on rigs with a repeatable disturbance the model lacks (5 N of cogging, a lens force in
motion): the simulated rig and, through the driver, the emulated rig in lock-step."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from dsa_mj.learn import ilc
from dsa_mj.loop.feedforward import load_feedforward
from dsa_mj.sim.replay import save_lens_force
from dsa_mj.trajectory.moves import tr1
from experiments import fast_positioning as fp
from experiments.common import RunOptions
from experiments.learn_options import LearnOptions
from experiments.run import run_experiment

FS = 20e3


def _gain_responses(g_f: float, g_c: float, impulses: int = 4, window: int = 200) -> ilc.Responses:
    """e responds to the feedforward as a pure gain: h_k = g_k delta."""
    h = np.zeros((impulses, 2, window))
    h[:, 0, 0], h[:, 1, 0] = g_f, g_c
    return ilc.Responses(fs_hz=FS, h=h)


def test_on_an_exact_model_the_error_shrinks_by_the_closed_form_factor():
    """J = (g_f, g_c) constant: s = sum |g_k|^2 / r_k = 2 / REGULARISATION^2 at every frequency, and
    with Q ~ q = 1 - LEAKAGE (a cutoff far above fs / 2) one trial leaves 1 - q gamma s / (s + 1) of
    the error."""
    g_f, g_c, gamma, n = 3e-7, -2e-8, 0.6, 4000
    filt = ilc.design(_gain_responses(g_f, g_c), n, gain=gamma, q_cutoff_hz=1e7)
    rng = np.random.default_rng(1)
    e0 = np.convolve(rng.standard_normal(n), np.ones(30) / 30, "same") * 1e-8
    f = filt.update(np.zeros((2, n)), e0)
    e1 = e0 + g_f * f[0] + g_c * f[1]
    s = 2 / ilc.REGULARISATION ** 2
    q = 1 - ilc.LEAKAGE
    np.testing.assert_allclose(e1, (1 - q * gamma * s / (s + 1)) * e0, rtol=1e-6,
                               atol=1e-9 * np.abs(e0).max())
    # the work is shared by what each input can do: f_k ~ conj(g_k) / r_k, i.e. f_c / f_f = g_f / g_c
    np.testing.assert_allclose(f[1], f[0] * g_f / g_c, rtol=1e-9, atol=1e-12)
    assert filt.rho_max < 1 and filt.q_tried_hz == ()


def test_trial_varying_noise_settles_where_the_closed_form_says_and_does_not_grow():
    """e_j = e_rep + g f_j + w_j, w_j white (sigma), x_j = g f_j: x_{j+1} = q (1 - a) x_j - q a (e_rep +
    w_j) (a = g L, q = 1 - LEAKAGE), so the error settles at the mean e_rep (1 - q) / (1 - q + q a) and
    the mean square of the rest at sigma^2 (1 + q^2 a^2 / (1 - q^2 (1 - a)^2))."""
    g, gamma, n, sigma = 2e-7, 0.9, 20000, 1e-9
    filt = ilc.design(_gain_responses(g, g), n, gain=gamma, q_cutoff_hz=1e7)
    rng = np.random.default_rng(2)
    e_rep = np.sin(np.linspace(0, 40, n)) * 50e-9
    f = np.zeros((2, n))
    ms = []
    for _ in range(40):
        e = e_rep + g * (f[0] + f[1]) + sigma * rng.standard_normal(n)
        ms.append(np.mean(e ** 2))
        f = filt.update(f, e)
    settled = np.mean(ms[20:])
    q = 1 - ilc.LEAKAGE
    s = 2 / ilc.REGULARISATION ** 2
    a = gamma * s / (s + 1)
    mean = e_rep * (1 - q) / (1 - q + q * a)
    noise = sigma ** 2 * (1 + q ** 2 * a ** 2 / (1 - q ** 2 * (1 - a) ** 2))
    assert settled == pytest.approx(np.mean(mean ** 2) + noise, rel=0.02)
    assert max(ms[20:]) < 1.1 * settled  # no growth


def test_the_check_refuses_a_model_its_responses_contradict():
    """Half the impulse responses of the opposite sign and smaller (-0.2 g against g): L from their
    mean (0.4 g) makes the error grow for those, |1 - J L| = 1 + 0.9 x 0.2 / 0.4 at every frequency;
    their 0.2 s window resolves 5 Hz, below the lowest Q filter's cutoff, so none helps, and the
    design says so in one line."""
    resp = _gain_responses(1e-7, 1e-8, window=4000)
    resp.h[::2] *= -0.2
    with pytest.raises(ilc.LearningDesignError, match=r"no Q filter from 3000 Hz down to 20 Hz") as err:
        ilc.design(resp, 8000, gain=0.9, q_cutoff_hz=3000.0)
    assert "\n" not in str(err.value)
    with pytest.raises(ilc.LearningDesignError, match=r"gain must be in \(0, 1\]"):
        ilc.design(_gain_responses(1e-7, 1e-8), 2000, gain=1.5)


@pytest.fixture(scope="module")
def disturbed_rig(tmp_path_factory):
    """A rig file: 5 N of motor cogging and a lens force in motion (3 mN along the speed, 1 mN at 50 Hz),
    on fast_positioning's smoke record; the model (models/dsa.xml's rig) has neither."""
    folder = tmp_path_factory.mktemp("disturbed")
    traj = tr1(t0_s=fp.SMOKE_T0_S)
    t = np.arange(round(fp.SMOKE_RECORD_S * FS)) / FS
    _, r_d, _ = traj.evaluate(t)
    moving = np.abs(r_d) > 1e-6
    force = 3e-3 * r_d / np.abs(r_d).max() + 1e-3 * np.sin(2 * np.pi * 50 * t) * moving
    save_lens_force(folder / "lens_force.npz", force, FS, "a cable's drag and a 50 Hz ripple")
    (folder / "rig.toml").write_text('[coarse]\ncogging_N = 5.0\n\n[disturbance]\nfile = "lens_force.npz"\n')
    return folder / "rig.toml"


def _targets_met(result: dict) -> dict[str, bool]:
    return {c["name"]: c["pass"] for c in result["checks"]}


def test_learning_on_the_simulated_rig_cuts_the_error_and_the_table_applies(tmp_path, disturbed_rig):
    opts = LearnOptions(move="tr1", trials=6, seed=3, smoke=True, out=tmp_path, rerun="off", quiet=True,
                        config=disturbed_rig, figures=False)
    out = run_experiment("learn", opts)
    trials = out["sim"]["trials"]
    assert [t["trial"] for t in trials] == list(range(6)) and out["status"] == "complete"
    first = trials[0]["max_abs_error_motion_m"]
    met = _targets_met(out)
    assert met["learning filter converges on the model (max |Q (1 - J L)| above 0 Hz)"]
    assert met["no growth: the last trial's rms error / the smallest"]
    # the target (a fifth within five trials) is met on 4 of 5 seeds at this record length
    # (docs/measured.md); here: a clear cut, and the target check reports the figure either way
    best = min(t["max_abs_error_motion_m"] for t in trials[1:])
    assert best <= first / 3
    target = next(c for c in out["checks"] if c["name"].startswith("error in motion within"))
    assert target["sim"] == pytest.approx(best / first) and target["pass"] == (best <= ilc_target() * first)
    ff = load_feedforward(tmp_path / "learn" / "feedforward.npz")
    assert ff.about["run"] == "tr1" and ff.about["best_trial"] == out["sim"]["best_trial"]
    # trial 0 ran without a table on trial 0 of seed 3: fast_positioning's Tr1 without a table, bit for bit
    plain = run_experiment("fast_positioning", RunOptions(seed=3, smoke=True, out=tmp_path / "plain",
                                                          rerun="off", quiet=True, config=disturbed_rig,
                                                          figures=False))
    assert plain["sim"]["tr1"]["max_abs_error_motion_m"] == first
    learned = run_experiment("fast_positioning", RunOptions(
        seed=3, smoke=True, out=tmp_path / "learned", rerun="off", quiet=True, config=disturbed_rig,
        figures=False, feedforward=tmp_path / "learn" / "feedforward.npz"))
    assert learned["provenance"]["feedforward"]["run"] == "tr1"
    assert learned["sim"]["tr1"]["max_abs_error_motion_m"] <= 0.5 * first  # the table, on a new trial
    assert learned["sim"]["tr2"]["max_abs_error_motion_m"] == plain["sim"]["tr2"]["max_abs_error_motion_m"]


def ilc_target() -> float:
    from experiments.learn import TARGET_REDUCTION

    return TARGET_REDUCTION


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_learning_through_the_driver_on_the_emulated_rig(tmp_path, rig_key_file, disturbed_rig):
    """Lock-step, the emulator drawing new floor and sensor noise every session (--vary-trials): the
    error in motion down to a fifth within five trials, no growth over twenty."""
    port = _free_udp_port()
    proc = subprocess.Popen([sys.executable, "-m", "dsa_mj.cli", "rig", "emulate", "--port", str(port),
                             "--mode", "lockstep", "--seed", "11", "--key", str(rig_key_file), "--config",
                             str(disturbed_rig), "--vary-trials"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120.0
        line = ""
        while "listening" not in line:
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            line = proc.stdout.readline()
        opts = LearnOptions(move="tr1", trials=20, seed=11, smoke=True, out=tmp_path, rerun="off", quiet=True,
                            config=disturbed_rig, figures=False, rig=f"127.0.0.1:{port}", arm=True,
                            rig_timeout_s=5.0, rig_key=rig_key_file)
        out = run_experiment("learn", opts)
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert len(out["sim"]["trials"]) == 20, out["sim"]["ended"]
    assert all(_targets_met(out).values()), json.dumps(out["checks"], indent=1)
    rms = [t["rms_error_m"] for t in out["sim"]["trials"]]
    assert len(set(rms)) == 20  # every trial its own noise


def test_the_learning_commands_refuse_bad_input_in_one_line(tmp_path, capsys):
    """Exit 2 and one line on stderr: an unknown move, too few trials, a gain outside (0, 1], a table
    for a run the experiment does not have, a table learned with another record's timing, a file that
    is not a table."""
    from dsa_mj.cli.main import main
    from dsa_mj.loop.feedforward import Feedforward

    smoke = ["--smoke", "--quiet", "--rerun", "off", "--out", str(tmp_path)]
    smoke_table = Feedforward(FS, np.zeros(10), np.zeros(10), {"run": "tr1", "t0_s": fp.SMOKE_T0_S}).save(
        tmp_path / "smoke.npz")
    (tmp_path / "junk.npz").write_bytes(b"junk")
    cases = [
        (["learn", "tr9", *smoke], "MOVE is tr1, tr2 or a move file; there is no file tr9"),
        (["repeat", "tr1", "--trials", "1", *smoke], "--trials must be >= 2"),
        (["learn", "tr1", "--trials", "0", *smoke], "the number of trials must be an integer in 1..1000"),
        (["learn", "tr1", "--gain", "1.5", *smoke], "the learning gain must be in (0, 1]"),
        (["run", "fine_loop", "--feedforward", str(smoke_table), *smoke], "was learned for the run 'tr1'"),
        (["run", "fast_positioning", "--feedforward", str(smoke_table), "--quiet", "--rerun", "off", "--out",
          str(tmp_path)], "learned with the move starting at 0.05 s, this run's starts at 0.5 s"),
        (["run", "fast_positioning", "--feedforward", str(tmp_path / "junk.npz"), *smoke],
         "not a readable feedforward file"),
    ]
    for argv, needle in cases:
        try:
            code = main(argv)
        except SystemExit as e:  # the parser's own refusals
            code = e.code
        err = capsys.readouterr().err
        assert code == 2, (argv, code, err)
        assert needle in err and err.strip().count("\n") == 0, (argv, err)


def test_the_moves_are_fast_positionings_runs():
    """A table names the run it was learned for as fast_positioning names it (the light options
    module cannot import the experiment to read it)."""
    from experiments.learn_options import MOVE_FILE_RUN, MOVE_NAMES

    assert fp.EXPERIMENT.trajectory_run == MOVE_FILE_RUN and MOVE_NAMES == fp.EXPERIMENT.runs
