"""The machinery of bench.robustness: the probe and its context, running real `simgen`
processes under timeouts, and the classifier of their outcomes (CLASSES, in order)."""


from __future__ import annotations

import fnmatch
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
import uuid
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

CLASSES = ("ok", "data-loss", "wrong-success", "crash", "traceback", "hang", "bad-error")
ALLOWED_EXIT = (0, 1, 2, 130)
TIMEOUT_S = 120.0
MEMORY_CAP_MB = 4096
LEFTOVER_GRACE_S = 5.0  # how long a probe's processes may take to end after its last one
ENV_MARK = "SIMGEN_ROBUSTNESS_PROBE"  # in every probe process's environment: finds its leftovers
STDERR_KEPT = 300
STDERR_KEPT_FAILED = 4000  # a probe that is not ok keeps the end of its stderr, tracebacks whole


def simgen_command() -> list[str]:
    """The `simgen` entry point of the running venv: the console script beside sys.executable."""
    script = Path(sys.executable).with_name("simgen")
    return [str(script)] if script.exists() else [sys.executable, "-m", "simgen.cli"]


@dataclass
class Proc:
    """One finished (or killed) process of a probe and what the probe expects of it."""

    argv: list
    code: int | None  # None: killed on its timeout
    stderr: str = ""
    stdout: str = ""
    seconds: float = 0.0
    max_rss_mb: float = 0.0
    sent_signal: bool = False  # the probe itself signalled it: a signal exit is no crash
    expect: str | None = None  # a fragment an exit-2 message must hold ("a|b": either)
    refuse: bool = False  # exit 0 is wrong: the input must be refused


@dataclass
class Outcome:
    """What a probe's run gives the classifier."""

    procs: list[Proc]
    lost: list[str] = field(default_factory=list)  # planted files gone or changed
    problem: str | None = None  # the probe's own check of the output, failed
    leftovers: list[str] = field(default_factory=list)  # processes that outlived the probe


def error_lines(stderr: str) -> list[str]:
    """The error message of a failed process: its stderr from the first line saying "error:"
    (notes printed before it are not the message), or all of it when none says so."""
    lines = [line for line in stderr.strip().splitlines() if line.strip()]
    first = next((i for i, line in enumerate(lines) if "error:" in line), 0)
    return lines[first:]


def classify(outcome: Outcome) -> tuple[str, str]:
    """(class, detail) of a probe's outcome: the first class of CLASSES' order that applies."""
    procs = outcome.procs
    if outcome.lost:
        return "data-loss", "; ".join(outcome.lost)
    for p in procs:
        if p.code is None:
            return "hang", f"ran past its timeout ({p.seconds:.0f} s): {_show(p.argv)}"
        if p.max_rss_mb > MEMORY_CAP_MB:
            return "hang", f"used {p.max_rss_mb:.0f} MB (cap {MEMORY_CAP_MB}): {_show(p.argv)}"
    if outcome.leftovers:
        return "hang", "processes outlived the probe: " + ", ".join(outcome.leftovers)
    for p in procs:
        if not p.sent_signal and p.code not in ALLOWED_EXIT:
            return "crash", f"exit {p.code}: {_show(p.argv)}"
    for p in procs:
        if "Traceback" in p.stderr:
            return "traceback", f"{_show(p.argv)}: {_last_line(p.stderr)}"
    succeeded = [p for p in procs if p.code == 0]
    if outcome.problem and succeeded:
        return "wrong-success", outcome.problem
    for p in procs:
        if p.refuse and p.code == 0:
            return "wrong-success", f"exit 0, expected a refusal ({p.expect or 'any'}): {_show(p.argv)}"
    for p in procs:
        if p.code == 2:
            lines = error_lines(p.stderr)
            if len(lines) != 1:
                return "bad-error", f"{len(lines)} error lines: {_show(p.argv)}: {p.stderr.strip()[:200]}"
            if p.expect and not any(f.lower() in lines[0].lower() for f in p.expect.split("|")):
                return "bad-error", f"message does not name {p.expect!r}: {lines[0]}"
    if outcome.problem:
        return "bad-error", outcome.problem
    return "ok", ""


def _show(argv: list) -> str:
    return " ".join(os.fsdecode(a) if isinstance(a, bytes) else str(a) for a in argv)[-240:]


def _last_line(text: str) -> str:
    lines = error_lines(text)
    return lines[-1] if lines else ""


def digest(path: Path) -> str | None:
    """sha256 of a file, of a folder's whole tree (names and bytes), or of a link's target name;
    None when nothing is there."""
    if path.is_symlink():
        return "link:" + os.readlink(path)
    if path.is_file():
        return hashlib.sha256(path.read_bytes()).hexdigest()
    if path.is_dir():
        h = hashlib.sha256()
        for sub in sorted(path.rglob("*")):
            h.update(os.fsencode(sub.relative_to(path)) + b"\0")
            h.update((digest(sub) or "").encode() if not sub.is_dir() else b"dir")
        return h.hexdigest()
    return None


def as_from_a_terminal(preexec=None) -> None:
    """In a probe's process before it runs simgen: SIGINT and SIGTERM at their default, as a
    command typed in a terminal gets them (a sweep started as a background job has SIGINT
    ignored, and its children would inherit that, so a Ctrl-C probe would test nothing); then
    the probe's own `preexec` (a resource limit)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if preexec is not None:
        preexec()


class Running:
    """A started process: its output goes to files in the probe folder (no pipe to fill)."""

    def __init__(self, argv: list, cwd: Path, env: dict, stem: str, preexec=None):
        self.argv = argv
        self.err_path = cwd / f".probe-{stem}.err"
        self.out_path = cwd / f".probe-{stem}.out"
        self.start = time.monotonic()
        self.sent_signal = False
        self.signalled_at: float | None = None  # seconds after the start
        self.result: Proc | None = None
        with open(self.out_path, "wb") as out, open(self.err_path, "wb") as err:
            self.popen = subprocess.Popen(argv, cwd=cwd, env=env, stdout=out, stderr=err,
                                          stdin=subprocess.DEVNULL, start_new_session=True,
                                          preexec_fn=lambda: as_from_a_terminal(preexec))

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.result is None and self._reap(os.WNOHANG) is None

    def signal(self, sig: int) -> None:
        """`sig` to the process's group (as Ctrl-C in a terminal would), if it still runs."""
        if self.alive():
            self.sent_signal = True
            if self.signalled_at is None:
                self.signalled_at = time.monotonic() - self.start
            try:
                os.killpg(self.pid, sig)
            except ProcessLookupError:
                pass

    def _reap(self, flags: int) -> Proc | None:
        pid, status, usage = os.wait4(self.pid, flags)
        if pid == 0:
            return None
        self.popen.returncode = os.waitstatus_to_exitcode(status)
        self.result = Proc(self.argv, self.popen.returncode, self._read(self.err_path),
                           self._read(self.out_path), time.monotonic() - self.start,
                           usage.ru_maxrss / 1024, self.sent_signal)
        return self.result

    @staticmethod
    def _read(path: Path) -> str:
        return path.read_bytes().decode("utf-8", errors="replace")

    def wait(self, timeout: float = TIMEOUT_S) -> Proc:
        """The finished process; on its timeout, SIGTERM then SIGKILL of its group (code None)."""
        deadline = self.start + timeout
        while self.result is None and time.monotonic() < deadline:
            if self._reap(os.WNOHANG) is None:
                time.sleep(0.02)
        if self.result is not None:
            return self.result
        seconds = time.monotonic() - self.start
        for sig, grace in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 30.0)):
            self.signal(sig)
            end = time.monotonic() + grace
            while self.alive() and time.monotonic() < end:
                time.sleep(0.05)
            if self.result is not None:
                break
        if self.result is None:
            self._reap(0)
        self.result.code, self.result.seconds = None, seconds
        return self.result


class Ctx:
    """A probe's folder, its planted files and the processes it runs."""

    def __init__(self, root: Path, shared: dict[str, Path], mark: str):
        self.root = root
        self.shared = shared
        self.env = {**os.environ, "PYOPENGL_PLATFORM": "egl", ENV_MARK: mark}
        self.started: list[Running] = []
        self.procs: list[Proc] = []
        self.kept: dict[Path, str | None] = {}
        self.problems: list[str] = []
        self.losses: list[str] = []

    def path(self, name: str | bytes) -> Path:
        return self.root / os.fsdecode(name)

    def copy(self, key: str, name: str | bytes | None = None) -> Path:
        """A copy of the shared dataset `key` in the probe folder (for probes that change it)."""
        dest = self.path(name or key)
        shutil.copytree(self.shared[key], dest, symlinks=True)
        return dest

    def plant(self, rel: str, data: bytes = b"the user's own file\n") -> Path:
        """A user's file, which must survive the probe byte for byte."""
        path = self.path(rel)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
        return self.keep(path)

    def keep(self, path: Path) -> Path:
        """Record what is at `path` now (a file, a tree, a link): it must be there unchanged at
        the end of the probe."""
        self.kept[path] = digest(path)
        return path

    def start(self, *args, limits: Callable | None = None) -> Running:
        argv = [*simgen_command(), *args]
        run = Running(argv, self.root, self.env, str(len(self.started)), limits)
        self.started.append(run)
        return run

    def finish(self, run: Running, timeout: float = TIMEOUT_S, expect: str | None = None,
               refuse: bool = False) -> Proc:
        proc = run.wait(timeout)
        proc.expect, proc.refuse = expect, refuse
        self.procs.append(proc)
        return proc

    def simgen(self, *args, timeout: float = TIMEOUT_S, expect: str | None = None,
               refuse: bool = False, limits: Callable | None = None) -> Proc:
        """`simgen ARGS` run to its end in the probe folder."""
        return self.finish(self.start(*args, limits=limits), timeout, expect, refuse)

    def lost(self, message: str) -> None:
        """Data the probe's own comparison found gone (beside the planted files)."""
        self.losses.append(message)

    def fail(self, message: str) -> None:
        """The probe's own check of the output failed."""
        self.problems.append(message)

    def wait_until(self, predicate: Callable[[], bool], run: Running, timeout: float = 60.0,
                   poll: float = 0.02) -> bool:
        """Poll `predicate` until it holds (True) or `run` ends or the timeout passes (False)."""
        def holds() -> bool:
            try:
                return bool(predicate())
            except OSError:  # what it looks at is being renamed or removed: not yet
                return False

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if holds():
                return True
            if not run.alive():
                return holds()
            time.sleep(poll)
        return False

    def outcome(self, mark: str) -> Outcome:
        for run in self.started:  # a probe that forgot a process: it is waited for here
            if run.result is None:
                self.finish(run, 10.0)
        lost = [f"{p.relative_to(self.root) if p.is_relative_to(self.root) else p}: "
                f"{'gone' if digest(p) is None else 'changed'}"
                for p, d in self.kept.items() if digest(p) != d] + self.losses
        problem = "; ".join(self.problems) or None
        return Outcome(self.procs, lost, problem, leftover_processes(mark))


def marked_running(mark: str) -> list:
    """The psutil processes carrying the probe's mark in their environment that still run."""
    import psutil

    found = []
    for proc in psutil.process_iter(["pid", "name", "cmdline"]):
        try:
            if proc.pid != os.getpid() and proc.environ().get(ENV_MARK) == mark \
                    and proc.status() != psutil.STATUS_ZOMBIE:
                found.append(proc)
        except (psutil.Error, OSError):
            continue
    return found


def leftover_processes(mark: str, grace_s: float = LEFTOVER_GRACE_S) -> list[str]:
    """Processes carrying the probe's mark that still run `grace_s` after the probe's last
    process ended (then killed). A child that was still starting when its parent died, and
    exits on its own as it finds the parent gone, is no leftover."""
    import psutil

    deadline = time.monotonic() + grace_s
    while (left := marked_running(mark)) and time.monotonic() < deadline:
        time.sleep(0.1)
    found = []
    for proc in left:
        try:
            line = " ".join(proc.info["cmdline"] or [proc.info["name"]])[:120]
            found.append(f"{line} ({proc.pid})")
            proc.kill()
        except (psutil.Error, OSError):
            continue
    return found


@dataclass(frozen=True)
class Probe:
    """One probe: `body(ctx)` sets up, runs its simgen commands through ctx and checks."""

    name: str
    defect: str  # "1".."22", "wording", or "-" for a probe of no listed defect
    category: str
    body: Callable[[Ctx], None]
    seconds: float = 3.0  # a rough estimate, for the sweep's time estimate
    quick: bool = False  # in the --quick subset


@dataclass
class Result:
    name: str
    defect: str
    category: str
    command: list[str]
    exit_codes: list
    seconds: float
    cls: str
    detail: str
    stderr: str

    def as_json(self) -> dict:
        return {"name": self.name, "defect": self.defect, "category": self.category,
                "command": self.command, "exit_code": self.exit_codes[-1] if self.exit_codes else None,
                "exit_codes": self.exit_codes, "seconds": round(self.seconds, 2), "class": self.cls,
                "detail": self.detail, "stderr": self.stderr}


def run_probe(probe: Probe, sweep_root: Path, shared: dict[str, Path]) -> Result:
    """`probe` in a fresh folder under `sweep_root`, classified; the folder removed after."""
    mark = uuid.uuid4().hex
    root = Path(tempfile.mkdtemp(prefix="probe-", dir=sweep_root))
    ctx = Ctx(root, shared, mark)
    start = time.monotonic()
    try:
        probe.body(ctx)
        cls, detail = classify(ctx.outcome(mark))
    except Exception:  # a bug of the probe itself, not of simgen
        ctx.outcome(mark)
        cls, detail = "probe-error", traceback.format_exc(limit=3)[-STDERR_KEPT:]
    seconds = time.monotonic() - start
    shutil.rmtree(root, ignore_errors=True)
    stderr = "\n".join(p.stderr.strip() for p in ctx.procs if p.stderr.strip())
    return Result(probe.name, probe.defect, probe.category,
                  [_show(p.argv) for p in ctx.procs], [p.code for p in ctx.procs], seconds, cls,
                  detail, stderr[:STDERR_KEPT] if cls == "ok" else stderr[-STDERR_KEPT_FAILED:])


def select(probes: list[Probe], only: str | None, quick: bool) -> list[Probe]:
    """The probes whose name matches the glob `only` (a plain word matches as a substring)."""
    if only:
        pattern = only if any(c in only for c in "*?[") else f"*{only}*"
        probes = [p for p in probes if fnmatch.fnmatch(p.name, pattern)]
    return [p for p in probes if p.quick] if quick else probes


def report_lines(results: list[Result], header: list[str]) -> list[str]:
    """robustness.md: counts per class and per defect, then every non-ok probe."""
    counts = Counter(r.cls for r in results)
    lines = [*header, "", "| Class | Probes |", "|---|---:|"]
    lines += [f"| {c} | {counts.get(c, 0)} |" for c in (*CLASSES, "probe-error") if
              c != "probe-error" or counts.get(c)]
    lines += ["", "| Defect | Probes | ok | not ok |", "|---|---:|---:|---:|"]
    for defect in sorted({r.defect for r in results}, key=_defect_order):
        rows = [r for r in results if r.defect == defect]
        ok = sum(r.cls == "ok" for r in rows)
        lines.append(f"| {defect} | {len(rows)} | {ok} | {len(rows) - ok} |")
    bad = [r for r in results if r.cls != "ok"]
    lines += ["", f"## Probes not ok ({len(bad)})", ""]
    for r in bad:
        lines.append(f"- **{r.name}** (defect {r.defect}, {r.category}): {r.cls}, exit "
                     f"{r.exit_codes}: {r.detail.strip()[:400]}".replace("\n", " "))
        if r.command:
            lines.append(f"  - `{r.command[-1][:300]}`")
    return lines


def _defect_order(defect: str) -> tuple:
    return (0, int(defect), "") if defect.isdigit() else (1, 0, defect)
