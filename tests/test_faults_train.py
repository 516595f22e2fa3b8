"""`simgen train` under bad input, faults and interruptions: exit code, one line, and what is
on disk is exactly what was there before."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from simgen_dator.checkpoint import read_checkpoint
from simgen_dator.cli import main as train_main
from simgen_dator.toyset import make_toy_reid_set

REPO = Path(__file__).resolve().parents[1]
OUTPUTS = ("last.pt", "best.pt", "log.jsonl")

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def toy_root(tmp_path_factory):
    return make_toy_reid_set(tmp_path_factory.mktemp("toy_reid"))


def _train(*args: str) -> int:
    return train_main([*map(str, args), "--quiet"])


@pytest.fixture(scope="module")
def trained(toy_root, tmp_path_factory):
    """A finished 2-step tiny run with evaluation, seed 3: last.pt, best.pt, log.jsonl."""
    out = tmp_path_factory.mktemp("trained")
    assert _train(toy_root, "--out", out, "--max-steps", "2", "--seed", "3") == 0
    return out


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _one_line_error(capsys, *fragments: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in err, err
    return err


def test_out_naming_a_file_or_under_a_file(toy_root, tmp_path, capsys):
    target = tmp_path / "notes.txt"
    target.write_text("keep me\n")
    assert _train(toy_root, "--out", target, "--max-steps", "1") == 2
    _one_line_error(capsys, f"--out {target} is a file, not a folder")
    assert _train(toy_root, "--out", target / "ckpt", "--max-steps", "1") == 2
    _one_line_error(capsys, f"is under {target}, which is a file")
    assert target.read_text() == "keep me\n" and sorted(tmp_path.iterdir()) == [target]


def test_bad_devices(toy_root, tmp_path, capsys):
    out = tmp_path / "ckpt"
    assert _train(toy_root, "--out", out, "--device", "bogus") == 2
    _one_line_error(capsys, "--device 'bogus' is not a torch device (cpu, cuda, cuda:N)")
    assert _train(toy_root, "--out", out, "--device", "mps") == 2
    _one_line_error(capsys, "--device 'mps': only cpu and cuda[:N] are supported")
    if not torch.cuda.is_available():
        assert _train(toy_root, "--out", out, "--device", "cuda") == 2
        _one_line_error(capsys, "--device cuda: this torch has no CUDA", "use --device cpu")
    assert not out.exists()


def test_paper_config_refuses_a_frozen_random_backbone(toy_root, tmp_path, capsys):
    out = tmp_path / "ckpt"
    assert _train(toy_root, "--config", "paper", "--out", out) == 2
    _one_line_error(capsys, "config 'paper' freezes its backbones", "--backbone-weights PATH",
                    "--random-backbone")
    assert _train(toy_root, "--out", out, "--backbone-family", "clip") == 2
    _one_line_error(capsys, "--backbone-family needs --backbone-weights")
    weights = tmp_path / "vit.pth"
    weights.write_bytes(b"x")
    assert _train(toy_root, "--config", "paper", "--out", out, "--random-backbone",
                  "--backbone-weights", weights) == 2
    _one_line_error(capsys, "--random-backbone and --backbone-weights contradict each other")
    assert not out.exists()


def test_resume_takes_the_options_from_the_checkpoint(toy_root, trained, tmp_path):
    """The issue's case: a run started with --seed 3, resumed without --seed, must go on with
    seed 3 and end where the uninterrupted run ends."""
    part, straight = tmp_path / "part", tmp_path / "straight"
    assert _train(toy_root, "--out", part, "--max-steps", "1", "--seed", "3",
                  "--eval-every", "0") == 0
    assert _train(toy_root, "--out", part, "--max-steps", "2", "--resume") == 0
    assert _train(toy_root, "--out", straight, "--max-steps", "2", "--seed", "3",
                  "--eval-every", "0") == 0
    a, b = read_checkpoint(part / "last.pt"), read_checkpoint(straight / "last.pt")
    assert a["seed"] == b["seed"] == 3 and a["run"]["eval_every"] == 0
    assert a["global_step"] == b["global_step"] == 2
    for key, value in b["model"].items():
        assert torch.equal(value, a["model"][key]), key
    assert "eval" not in (part / "log.jsonl").read_text()  # --eval-every 0 came back too


@pytest.mark.parametrize("flags, message", [
    (("--seed", "0"), "--seed 0 differs from the checkpoint's 3"),
    (("--epochs", "5"), "--epochs 5 differs from the checkpoint's 60"),
    (("--eval-every", "2"), "--eval-every 2 differs from the checkpoint's 1"),
    (("--config", "paper"), "is from config 'tiny', not 'paper'"),
    (("--random-backbone",), "--random-backbone: the checkpoint's run did not use it"),
])
def test_resume_with_a_differing_option_is_refused(toy_root, trained, capsys, flags, message):
    before = _snapshot(trained)
    assert _train(toy_root, "--out", trained, "--max-steps", "3", "--resume", *flags) == 2
    _one_line_error(capsys, message)
    assert _snapshot(trained) == before


@pytest.mark.parametrize("drop", ["optimizer", "num_classes", "model", "seed"])
def test_checkpoint_with_missing_keys(toy_root, trained, tmp_path, capsys, drop):
    import simgen_dator
    from simgen.errors import UserError

    state = torch.load(trained / "last.pt", weights_only=True)
    del state[drop]
    broken = tmp_path / "ckpt"
    broken.mkdir()
    torch.save(state, broken / "last.pt")
    before = _snapshot(broken)
    assert _train(toy_root, "--out", broken, "--resume") == 2
    _one_line_error(capsys, f"lacks '{drop}'", "not a complete DATOR checkpoint")
    assert _snapshot(broken) == before
    if drop in ("model", "num_classes"):  # what inference needs
        with pytest.raises(UserError, match=f"lacks '{drop}'"):
            simgen_dator.load(broken / "last.pt")
    else:
        assert simgen_dator.load(broken / "last.pt").dim == 128


def test_checkpoint_with_a_mistyped_or_foreign_model(toy_root, trained, tmp_path, capsys):
    state = torch.load(trained / "last.pt", weights_only=True)
    broken = tmp_path / "ckpt"
    broken.mkdir()
    torch.save({**state, "epoch": "1"}, broken / "last.pt")
    assert _train(toy_root, "--out", broken, "--resume") == 2
    _one_line_error(capsys, "'epoch' should be int, got str")
    model = dict(state["model"])
    model.pop(next(k for k in model if k.startswith("fusion.")))
    torch.save({**state, "model": model}, broken / "last.pt")
    before = _snapshot(broken)
    assert _train(toy_root, "--out", broken, "--resume") == 2
    _one_line_error(capsys, "does not match its own config: missing fusion.")
    assert _snapshot(broken) == before


def test_overwrite_replaces_only_after_the_first_checkpoint(toy_root, trained, tmp_path):
    out = tmp_path / "ckpt"
    out.mkdir()
    for name in OUTPUTS:
        (out / name).write_bytes((trained / name).read_bytes())
    assert _train(toy_root, "--out", out, "--max-steps", "1", "--overwrite",
                  "--eval-every", "0") == 0
    # The new run evaluates nothing, so its best.pt is its last checkpoint; nothing of the old
    # run is left, hidden or not.
    assert sorted(p.name for p in out.iterdir()) == ["best.pt", "last.pt", "log.jsonl", "loss.png"]
    assert read_checkpoint(out / "last.pt")["global_step"] == 1
    assert read_checkpoint(out / "best.pt")["global_step"] == 1
    assert len((out / "log.jsonl").read_text().splitlines()) == 1


def test_interrupted_overwrite_keeps_the_old_checkpoints(trained, tmp_path):
    """Ctrl-C during the new run's first epoch: exit 130, the old files back byte for byte."""
    big = make_toy_reid_set(tmp_path / "big", crops_per_id=300)  # a first epoch of ~75 steps
    out = tmp_path / "ckpt"
    out.mkdir()
    for name in OUTPUTS:
        (out / name).write_bytes((trained / name).read_bytes())
    before = _snapshot(out)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "simgen.cli", "train", str(big), "--out", str(out), "--overwrite",
         "--quiet", "--threads", "1"],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while len(list(out.glob(".*.overwritten-*"))) < len(OUTPUTS):  # training has begun
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "training did not start"
            time.sleep(0.02)
        assert not (out / "last.pt").exists()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "simgen train: interrupted"
    assert _snapshot(out) == before  # nothing new, nothing hidden left behind


def test_quiet_and_its_old_spelling(toy_root, tmp_path, capsys):
    import argparse

    from simgen_dator.cli import add_train_arguments

    parser = argparse.ArgumentParser()
    add_train_arguments(parser)
    for flag in ("--quiet", "--no-progress"):
        assert parser.parse_args([str(toy_root), "--out", "x", flag]).quiet is True
    assert parser.parse_args([str(toy_root), "--out", "x"]).quiet is False
    text = parser.format_help()
    assert "--quiet" in text and "--no-progress" not in text
    assert train_main([str(toy_root), "--out", str(tmp_path / "c"), "--max-steps", "1",
                       "--eval-every", "0", "--no-progress"]) == 0
    assert capsys.readouterr().err == ""  # no bars, no log lines


# ------------------------------------------------------------------ bounded options (audit G3)

BAD_FLAGS = [
    (["--threads", "100000"], "--threads: 100000 is outside [1, 256]"),  # was SIGSEGV
    (["--threads", "0"], "--threads: 0 is outside [1, 256]"),
    (["--seed", "-1"], "--seed: -1 is outside [0, 4294967295]"),  # was a traceback
    (["--seed", "99999999999999999999"], "--seed: 99999999999999999999 is outside [0, "),
    (["--seed", "4294967296"], "--seed: 4294967296 is outside [0, 4294967295]"),
    (["--epochs", "1000000000000"], "--epochs: 1000000000000 is outside [1, 100000]"),  # ran
    (["--epochs", "0"], "--epochs: 0 is outside [1, 100000]"),
    (["--epochs", "1e12"], "argument --epochs: invalid integer '1e12'"),
    (["--max-steps", "0"], "--max-steps: 0 is outside [1, 100000000]"),
    (["--max-steps", "100000001"], "--max-steps: 100000001 is outside [1, 100000000]"),
    (["--eval-every", "-1"], "--eval-every: -1 is outside [0, 100000]"),
    (["--eval-every", "100001"], "--eval-every: 100001 is outside [0, 100000]"),
    (["--path-threads", "3"], "argument --path-threads: invalid choice: 3"),
    (["--config", "huge"], "--config: unknown DATOR config 'huge' (known: paper, tiny)"),
]


@pytest.mark.parametrize(("flags", "match"), BAD_FLAGS, ids=lambda v: " ".join(v)
                         if isinstance(v, list) else None)
def test_numeric_flags_are_bounded_before_any_work(tmp_path, capsys, flags, match):
    """Checked before anything is read or written: the ReID set does not even exist, and an
    --out holding a file of the user's keeps it."""
    from simgen import cli

    out = tmp_path / "ckpt"
    out.mkdir()
    (out / "keep.txt").write_text("mine\n")
    missing = tmp_path / "no_reid_set"
    for run, prefix in ((cli.main, "simgen train: error: "),
                        (train_main, ("python -m simgen_dator.cli: error: ", "error: "))):
        for target in (out, tmp_path / "new" / "ckpt"):
            args = [*(["train"] if run is cli.main else []), str(missing), "--out", str(target),
                    "--quiet", *flags]
            try:
                code = run(args)
            except SystemExit as exc:  # a flag argparse itself refuses
                code = exc.code
            err = _one_line_error(capsys, match)
            assert code == 2 and err.startswith(prefix), err
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == [
        Path("ckpt"), Path("ckpt/keep.txt")]


def test_the_python_api_checks_the_same_bounds(toy_root, tmp_path):
    from simgen.errors import UserError
    from simgen_dator.train import train

    for kwargs, match in [({"threads": 100000}, r"^--threads: 100000 is outside \[1, 256\]$"),
                          ({"seed": -1}, r"^--seed: -1 is outside \[0, 4294967295\]$"),
                          ({"seed": True}, r"^--seed: expected an integer, got true$"),
                          ({"epochs": 2.0}, r"^--epochs: expected an integer, got 2.0$"),
                          ({"path_threads": 3}, r"^--path-threads: 3 is outside \[1, 2\]$")]:
        with pytest.raises(UserError, match=match):
            train(toy_root, "tiny", tmp_path / "ckpt", progress=False, **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_the_bounds_themselves_are_accepted(toy_root, tmp_path, capsys):
    out = tmp_path / "ckpt"
    assert _train(toy_root, "--out", out, "--seed", "4294967295", "--max-steps", "1",
                  "--eval-every", "100000", "--threads", "1", "--path-threads", "1") == 0
    state = read_checkpoint(out / "last.pt")
    assert state["seed"] == 4294967295 and state["global_step"] == 1
    assert state["run"]["eval_every"] == 100000
    assert json.loads((out / "log.jsonl").read_text())["eval"]  # the last round evaluates


def test_help_states_the_ranges():
    import argparse

    from simgen_dator.cli import add_train_arguments

    parser = argparse.ArgumentParser()
    add_train_arguments(parser)
    text = " ".join(parser.format_help().split())
    for fragment in ("--threads THREADS torch intra-op CPU threads, 1 to 256",
                     "seed, 0 to 4294967295 (default 0)", "epoch count, 1 to 100000",
                     "in total, 1 to 100000000", "every N epochs, 0 to 100000"):
        assert fragment in text, fragment


@pytest.mark.parametrize(("line", "match"), [
    ("epochs = 0", "dator.epochs: 0 is outside [1, 100000]"),
    ("epochs = 1e12", "dator.epochs: expected an integer, got 1000000000000.0"),
    ("max_steps = 0", "dator.max_steps: 0 is outside [1, 100000000]"),
    ("threads = 100000", "dator.threads: 100000 is outside [1, 256]"),
    ("seed = -1", "dator.seed: -1 is outside [0, 4294967295]"),
    ('config = "huge"', "dator.config: unknown DATOR config 'huge' (known: paper, tiny)"),
    ("eval_every = 2", "dator: unknown key 'eval_every'"),
])
def test_suite_dator_section_is_checked_by_the_train_rules(line, match):
    import re
    import tomllib

    from simgen.errors import UserError
    from simgen_eval.regression.suite import parse_suite

    text = (REPO / "eval" / "suites" / "ci.toml").read_text()
    key = line.split(" ")[0]
    start = text.index("[dator]\n")
    end = text.index("\n[", start)  # the [dator] section only
    section, n = re.subn(rf"^{key} = .*$", line, text[start:end], count=1, flags=re.M)
    if n == 0:
        section = section.replace("[dator]\n", f"[dator]\n{line}\n", 1)
    with pytest.raises(UserError) as info:
        parse_suite(tomllib.loads(text[:start] + section + text[end:]), "ci")
    assert match in str(info.value) and "\n" not in str(info.value), str(info.value)


def test_suite_dator_fields_are_the_train_options():
    import dataclasses

    from simgen_dator.config import TrainOptions
    from simgen_eval.regression.suite import DatorSpec

    train = {f.name: f.metadata for f in dataclasses.fields(TrainOptions)}
    for f in dataclasses.fields(DatorSpec):
        if f.name == "seeds":  # the suite's own: one training per seed
            continue
        same = {k: v for k, v in train[f.name].items() if k != "flag"}
        assert dict(f.metadata) == same, f.name
    assert DatorSpec() == DatorSpec(config="tiny", epochs=None, max_steps=None, seed=0, threads=1)


def test_path_threads_hold_ctrl_c_until_the_next_step():
    """Ctrl-C inside a two-thread step is raised when the next step begins (never inside the
    threads' autograd work), and the previous SIGINT handler is back afterwards."""
    from simgen_dator.step import PathThreads

    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        with PathThreads() as paths:
            os.kill(os.getpid(), signal.SIGINT)  # arrives "during a step": held
            time.sleep(0.05)
            assert paths.interrupted
            paths.check_interrupt()  # what the next step does first
    assert signal.getsignal(signal.SIGINT) is before
    with pytest.raises(KeyboardInterrupt):  # held through the last step: raised at the end
        with PathThreads():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
    assert signal.getsignal(signal.SIGINT) is before
