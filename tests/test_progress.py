"""dsa_mj.runtime.progress: plain lines on a pipe (exactly today's), a tqdm bar with ETA on a terminal."""

from __future__ import annotations

import io

import pytest

from dsa_mj.runtime.progress import Progress


class FakeTerminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_plain_lines_on_a_pipe_are_todays_progress_lines():
    out = io.StringIO()
    with Progress(2.5, "s", name="fast_positioning", file=out) as p:
        assert not p.tty  # a StringIO is no terminal
        p.line("Tr1: 2.50 s record, move from 0.01 s")
        for _ in range(5):
            p.update(0.5)
    assert out.getvalue().splitlines() == [
        "[fast_positioning] Tr1: 2.50 s record, move from 0.01 s",
        "[fast_positioning] t = 0.50 / 2.50 s",
        "[fast_positioning] t = 1.00 / 2.50 s",
        "[fast_positioning] t = 1.50 / 2.50 s",
        "[fast_positioning] t = 2.00 / 2.50 s",
        "[fast_positioning] t = 2.50 / 2.50 s",
    ]


def test_plain_every_thins_frequent_updates_and_counts_print_once():
    out = io.StringIO()
    with Progress(1.2, "s", name="x", file=out, tty=False, plain_every=0.5) as p:
        for k in range(1, 13):  # 0.1 s steps
            p.update_to(k / 10)
        p.update_to(1.2)  # the end again: no second line
    assert out.getvalue().splitlines() == ["[x] t = 0.50 / 1.20 s", "[x] t = 1.00 / 1.20 s",
                                           "[x] t = 1.20 / 1.20 s"]


def test_whole_items_without_label_or_name():
    out = io.StringIO()
    with Progress(3, "experiments", label="", decimals=0, file=out, tty=False) as p:
        p.update(1)
        p.update(5)  # clipped to the total
        p.line("done")
    assert out.getvalue().splitlines() == ["1 / 3 experiments", "3 / 3 experiments", "done"]


def test_quiet_prints_nothing_in_either_mode():
    for tty in (False, True):
        out = FakeTerminal()
        with Progress(1.0, file=out, tty=tty, quiet=True) as p:
            p.update(0.5)
            p.line("hello")
        assert out.getvalue() == "" and p.done == 0.5


def test_a_terminal_gets_a_bar_with_eta_and_messages_above_it():
    out = FakeTerminal()
    with Progress(2.5, "s", name="fast_positioning", file=out) as p:
        assert p.tty  # asked the stream
        p.update(0.5)
        p.line("Tr2: 0.60 s record")
        p.update_to(2.5)
    text = out.getvalue()
    assert "\r" in text  # redrawn in place, not one line per update
    assert "[fast_positioning] Tr2: 0.60 s record\n" in text  # a whole line of its own
    final = text.rsplit("\r", 1)[-1]
    assert final.startswith("fast_positioning: 100%|") and "| 2.50/2.50 s [" in final
    assert final.rstrip().endswith("<00:00]")  # elapsed < remaining (the ETA), 0 at the end
    assert "t = " not in text  # no plain count lines on a terminal
    assert text.endswith("\n")  # closed: the bar stays, the prompt starts on a new line


def test_forced_tty_modes_override_the_stream():
    plain = FakeTerminal()
    with Progress(1.0, file=plain, tty=False) as p:
        p.update(1.0)
    assert plain.getvalue() == "t = 1.00 / 1.00 s\n"
    bar = io.StringIO()
    with Progress(1.0, file=bar, tty=True) as p:
        p.update(1.0)
    assert "100%|" in bar.getvalue()


def test_the_bar_is_closed_when_the_work_fails():
    out = FakeTerminal()
    with pytest.raises(RuntimeError), Progress(1.0, file=out) as p:
        p.update(0.25)
        raise RuntimeError("boom")
    assert out.getvalue().endswith("\n") and " 25%|" in out.getvalue()


def test_bad_totals_are_refused():
    for total in (0, -1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="total"):
            Progress(total)
    with pytest.raises(ValueError, match="plain_every"):
        Progress(1.0, plain_every=0)


def test_plain_counts_off_prints_only_the_messages_on_a_pipe_and_still_draws_the_bar():
    out = io.StringIO()
    with Progress(2, "runs", name="reproduce", label="", decimals=0, file=out, plain_counts=False) as p:
        p.line("2 runs in 2 processes")
        p.update(1)
        p.line("1/2 friction (seed 0): ok")
        p.update(1)
    assert out.getvalue().splitlines() == ["[reproduce] 2 runs in 2 processes",
                                           "[reproduce] 1/2 friction (seed 0): ok"]
    term = FakeTerminal()
    with Progress(2, "runs", name="reproduce", label="", decimals=0, file=term, plain_counts=False) as p:
        p.update(2)
    assert "| 2/2 runs [" in term.getvalue().rsplit("\r", 1)[-1]


def test_a_run_context_prints_its_messages_above_the_loops_bar(tmp_path):
    """ctx.progress goes through the bar of the loop running now (on a pipe: today's lines)."""
    from experiments.common import RunContext, RunOptions
    from experiments.registry import SUITE

    ctx = RunContext(experiment=SUITE["fast_positioning"], options=RunOptions(), params=None,
                     design_params=None, folder=tmp_path, figures=tmp_path)
    out = io.StringIO()
    import contextlib

    with contextlib.redirect_stderr(out):
        ctx.progress("before")
        with ctx.progress_bar(1.0) as bar:
            assert ctx.bar is bar and not bar.tty
            ctx.progress("during")
            bar.update_to(0.5)
        assert ctx.bar is None
    assert out.getvalue().splitlines() == ["[fast_positioning] before", "[fast_positioning] during",
                                           "[fast_positioning] t = 0.50 / 1.00 s"]
