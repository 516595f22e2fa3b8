"""bench.robustness: the classifier on crafted process results, the process handling (timeouts,
leftover processes), the selection and report, and one real probe of the table end to end."""

import os
import subprocess
import sys
import time

import pytest

from bench import robustness_core as robustness
from bench.robustness_core import Ctx, Outcome, Probe, Proc, classify


def proc(code, stderr="", **kw) -> Proc:
    return Proc(["simgen", "x"], code, stderr, **kw)


def test_a_clean_refusal_and_a_success_are_ok():
    assert classify(Outcome([proc(0), proc(2, "simgen x: error: --margin: nan is not finite\n",
                                          expect="--margin")])) == ("ok", "")


def test_a_planted_file_removed_is_data_loss(tmp_path):
    ctx = Ctx(tmp_path, {}, "mark")
    planted = ctx.plant("user/keep.txt")
    ctx.plant("user/other.txt")
    planted.unlink()
    cls, detail = classify(ctx.outcome("mark"))
    assert cls == "data-loss" and "user/keep.txt: gone" in detail and "other" not in detail


def test_a_planted_tree_changed_is_data_loss_even_when_the_process_crashed(tmp_path):
    ctx = Ctx(tmp_path, {}, "mark")
    folder = ctx.path("earlier")
    folder.mkdir()
    (folder / "a.bin").write_bytes(b"1")
    ctx.keep(folder)
    (folder / "a.bin").write_bytes(b"2")
    outcome = ctx.outcome("mark")
    outcome.procs.append(proc(-11))
    assert classify(outcome)[0] == "data-loss"


@pytest.mark.parametrize("code", [-11, -9, 139, 3])
def test_a_signal_or_an_unknown_exit_code_is_a_crash(code):
    assert classify(Outcome([proc(code)]))[0] == "crash"


def test_a_signal_the_probe_sent_is_no_crash():
    assert classify(Outcome([proc(-9, sent_signal=True)]))[0] == "ok"


def test_a_traceback_on_stderr_is_a_traceback_whatever_the_exit_code():
    err = "Traceback (most recent call last):\n  File \"x\"\nValueError: nope\n"
    assert classify(Outcome([proc(1, err)])) == ("traceback", "simgen x: ValueError: nope")


def test_a_timeout_or_unbounded_memory_or_a_leftover_is_a_hang():
    assert classify(Outcome([proc(None, seconds=120)]))[0] == "hang"
    assert classify(Outcome([proc(0, max_rss_mb=robustness.MEMORY_CAP_MB + 1)]))[0] == "hang"
    assert classify(Outcome([proc(0)], leftovers=["raylet (12)"]))[0] == "hang"


def test_a_two_line_error_or_one_not_naming_the_fault_is_a_bad_error():
    two = "simgen x: error: bad\nsecond line\n"
    assert classify(Outcome([proc(2, two)]))[0] == "bad-error"
    vague = proc(2, "simgen x: error: something went wrong\n", expect="--frames")
    assert classify(Outcome([vague]))[0] == "bad-error"
    either = proc(2, "simgen x: error: output folder exists: TT\n", expect="another|exist")
    assert classify(Outcome([either]))[0] == "ok"


def test_exit_0_where_a_refusal_was_due_or_the_check_failed_is_wrong_success():
    assert classify(Outcome([proc(0, refuse=True)]))[0] == "wrong-success"
    assert classify(Outcome([proc(0), proc(0)], problem="both exit 0")) == \
        ("wrong-success", "both exit 0")
    assert classify(Outcome([proc(2, "simgen x: error: no\n")], problem="no output"))[0] == \
        "bad-error"


def test_a_process_past_its_timeout_is_killed_with_its_group(tmp_path):
    run = robustness.Running([sys.executable, "-c", "import time; time.sleep(60)"], tmp_path,
                             dict(os.environ), "t")
    start = time.monotonic()
    result = run.wait(timeout=0.5)
    assert result.code is None and time.monotonic() - start < 30
    assert classify(Outcome([result]))[0] == "hang"


def test_processes_carrying_the_mark_are_found_and_ended():
    mark = "test-mark-leftover"
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"],
                             env={**os.environ, robustness.ENV_MARK: mark})
    try:
        deadline = time.monotonic() + 10
        found = []
        while not found and time.monotonic() < deadline:
            found = robustness.leftover_processes(mark, grace_s=0)
        assert any(str(child.pid) in name and "time.sleep(60)" in name for name in found)
        assert child.wait(timeout=10) != 0
    finally:
        child.kill()
        child.wait()


def test_a_process_that_ends_on_its_own_within_the_grace_is_no_leftover():
    mark = "test-mark-ends-soon"
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(0.5)"],
                             env={**os.environ, robustness.ENV_MARK: mark})
    try:
        assert robustness.leftover_processes(mark, grace_s=60) == []
        assert child.wait(timeout=10) == 0  # it ended by itself, not killed
    finally:
        child.kill()
        child.wait()


def test_select_and_the_report():
    probes = [Probe(name, "1", "c", lambda ctx: None, quick=name == "b-two") for name in
              ("a-one", "b-two", "c-three")]
    assert [p.name for p in robustness.select(probes, "two", False)] == ["b-two"]
    assert [p.name for p in robustness.select(probes, "[ac]-*", False)] == ["a-one", "c-three"]
    assert [p.name for p in robustness.select(probes, None, True)] == ["b-two"]
    results = [robustness.Result("a-one", "1", "c", ["simgen x"], [2], 1.0, "ok", "", ""),
               robustness.Result("b-two", "7", "c", ["simgen y"], [0], 1.0, "wrong-success",
                                 "a mix", "")]
    text = "\n".join(robustness.report_lines(results, ["# t"]))
    assert "| ok | 1 |" in text and "| wrong-success | 1 |" in text
    assert "| 7 | 1 | 0 | 1 |" in text and "**b-two**" in text and "**a-one**" not in text


def test_a_table_probe_end_to_end(tmp_path):
    """A real probe of the table: an empty assets.toml is refused in one line naming it."""
    from bench import robustness_probes

    probe, = [p for p in robustness_probes.PROBES if p.name == "asset-zero-assets.toml"]
    result = robustness.run_probe(probe, tmp_path, {})
    assert result.cls == "ok", result
    assert result.exit_codes == [2] and "assets.toml" in result.stderr
    assert list(tmp_path.iterdir()) == []  # the probe's folder is gone


def test_the_table_names_each_probe_once_and_a_quick_subset():
    from bench.robustness import all_probes

    probes = all_probes()
    names = [p.name for p in probes]
    assert len(names) == len(set(names))
    assert 800 <= len(names) <= 1000
    assert 30 <= sum(p.quick for p in probes) <= 50
    defects = {p.defect for p in probes}
    assert {str(n) for n in range(1, 23)} <= defects and "wording" in defects


def test_a_probe_process_gets_sigint_as_from_a_terminal_even_where_the_sweep_ignores_it(tmp_path):
    """A sweep run as a background job has SIGINT ignored; its probes' processes must not."""
    import signal

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        run = robustness.Running([sys.executable, "-c", "import signal, time; print(signal.getsignal("
                                  "signal.SIGINT) is signal.default_int_handler, flush=True); "
                                  "time.sleep(60)"], tmp_path, dict(os.environ), "t")
        deadline = time.monotonic() + 60
        while run.out_path.read_text() == "" and time.monotonic() < deadline:
            time.sleep(0.02)
        run.signal(signal.SIGINT)
        result = run.wait(60)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert result.stdout == "True\n"
    # Python's handler raised it; uncaught, the interpreter ends itself by SIGINT
    assert result.code == -signal.SIGINT and "KeyboardInterrupt" in result.stderr
