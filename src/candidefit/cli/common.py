"""What the command modules share: the common options, the flags of library arguments, the
one-JSON-object printer, the one-line messages, the progress bar, the commands' decorators and
help classes."""

from __future__ import annotations

import functools
import json
import re
import sys
from typing import Any, NoReturn

import typer

from candidefit.util.paths import output_folder, shown_path

__all__ = ["ModelOpt", "ModelPathOpt", "JsonOpt", "print_json", "json_printed", "flag_names", "cli_message", "flagged",
           "error_line", "warning_line", "stderr_line", "stdout_line", "ProgressBar", "HelpCommand", "HelpGroup",
           "SCHEMES", "output_folder", "output_kept_only_if_written", "note_cold_kernels", "interruptible",
           "printable"]

#: In a help text: the landmark scheme names (:data:`candidefit.fit.schemes.SCHEME_NAMES`), filled
#: in when the help is shown (no NumPy import at start-up).
SCHEMES = "{schemes}"

#: The plain metavar of each of Typer's type labels (``<float>``, ``<int range>``) in ``--help``.
_METAVARS = {"float": "FLOAT", "int": "INT", "str": "TEXT", "path": "PATH", "file": "FILE", "dir": "DIR"}

def _model_path(value: str):
    """``--model``'s path (an empty one is refused: it would be the current folder)."""
    from pathlib import Path

    if not value:
        raise typer.BadParameter("an empty path: give the .wfm file")
    return Path(value)


ModelOpt = typer.Option(None, "--model", parser=_model_path, metavar="PATH",
                        help="CANDIDE-3 .wfm file (default: the one 'candidefit model path' finds).")
#: ``model path``'s ``--model``: the places it searches (without naming itself).
ModelPathOpt = typer.Option(None, "--model", parser=_model_path, metavar="PATH",
                            help="CANDIDE-3 .wfm file to look at first (then $CANDIDEFIT_MODEL, the per-user data "
                            "folder, candide3/ in $CANDIDEFIT_SHARED and in a checkout's ../shared).")
JsonOpt = typer.Option(False, "--json", help="Print exactly one JSON object on stdout.")

#: What ``str.splitlines`` breaks a line at, and the other control characters (C0, DEL, C1).
_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]")


#: The library arguments that a command's parameter calls otherwise (library name: parameter name).
ALIASES = {"path": "model", "out": "output", "detector": "detector_name"}


def env_shared(folder: str):
    """``$CANDIDEFIT_SHARED/FOLDER`` when that variable is set, else None (InputError: no such folder)."""
    import os
    from pathlib import Path

    from candidefit.errors import InputError
    from candidefit.util.paths import SHARED_ENV_VAR

    root = os.environ.get(SHARED_ENV_VAR)
    if root and not Path(root).is_dir():
        raise InputError("CANDIDEFIT_SHARED names no folder: set it to the data folder or unset it", root)
    return Path(root) / folder if root else None


@functools.lru_cache(maxsize=1)
def flag_names() -> dict[str, str]:
    """The flag of each parameter of every command (its longest name; an argument: its metavar), and of
    the library arguments of :data:`ALIASES`."""
    from candidefit.cli.app import app

    options: dict[str, str] = {}
    arguments: dict[str, str] = {}

    def walk(command) -> None:
        for p in command.params:
            long = [o for o in p.opts if o.startswith("--")]
            if long:
                options.setdefault(p.name, max(long, key=len))
            else:
                arguments.setdefault(p.name, (p.metavar or p.name).upper())
        for sub in getattr(command, "commands", {}).values():
            walk(sub)

    walk(typer.main.get_command(app))
    table = {**arguments, **options}
    return {**table, **{lib: table[name] for lib, name in ALIASES.items()}}


def cli_message(exc) -> str:
    """The one-line message of a candidefit error, its argument named by its flag
    (:func:`flag_names`, :meth:`~candidefit.errors.InputError.named`, :func:`flagged`), a library hint
    ``give NAME='VALUE'`` as ``give --FLAG VALUE`` and ``fit_image (candidefit fit)`` as ``candidefit fit``."""
    flags = flag_names()
    flag = flags.get(getattr(exc, "param", None) or "")
    text = re.sub(r"\b[a-z]+_\w+ \((candidefit \w+)\)", r"\1", str(exc.named(flag) if flag else exc))
    return flagged(re.sub(r"\bgive (\w+)='([^']*)'", lambda m: f"give {flags[m[1]]} {m[2]}" if m[1] in flags
                          else m[0], text))


#: Library words a message names an argument with, and the flag that sets it (:func:`flagged`).
FLAG_WORDS = {"resume=False": "--restart", "retry_failed=True": "--retry-failed", "(image_size)": "(--image-size)",
              ": max_pixels ": ": --max-pixels ", "at least min_score (": "at least --min-score (",
              "a lower min_score)": "a lower --min-score)", "give focal_length": "give --focal-length",
              "(camera='pinhole' does)": "(--camera pinhole does)", "with overlays=False": "without --overlays",
              ": detect_every ": ": --detect-every "}


def flagged(message: str) -> str:
    """``message`` naming flags where the library names its arguments (:data:`FLAG_WORDS`).

    >>> flagged("no face found scoring at least min_score (2 below it: try a lower min_score)")
    'no face found scoring at least --min-score (2 below it: try a lower --min-score)'
    """
    for words, flag in FLAG_WORDS.items():
        message = message.replace(words, flag)
    return message


def print_json(obj) -> None:
    """Write ``obj`` as exactly one JSON object on stdout (NaN refused), SIGINT and SIGTERM held back."""
    from candidefit.util.signals import signals_deferred

    text = json.dumps(obj, indent=2, allow_nan=False) + "\n"  # ASCII (ensure_ascii)
    with signals_deferred():
        _write_all(text)
    _JSON_PRINTED[0] += 1


#: How many objects :func:`print_json` has written (in this process).
_JSON_PRINTED = [0]


def json_printed() -> int:
    """How many JSON objects :func:`print_json` has written so far (in this process)."""
    return _JSON_PRINTED[0]


def _write_all(text: str) -> None:
    """Write all of ``text`` to stdout and flush (a write a signal interrupts is continued)."""
    buffer = getattr(sys.stdout, "buffer", None)
    if buffer is None:  # a text-only stream (a test's capture)
        sys.stdout.write(text)
        sys.stdout.flush()
        return
    sys.stdout.flush()
    view = memoryview(text.encode(sys.stdout.encoding or "utf-8"))
    while view:
        view = view[buffer.write(view):]
    buffer.flush()


def stderr_line(text: str) -> None:
    """Write ``text`` as exactly one line on stderr (:func:`_one_line`)."""
    _write_line(sys.stderr, text)


def stdout_line(text: str) -> None:
    """Write ``text`` as exactly one line on stdout (:func:`_one_line`)."""
    _write_line(sys.stdout, text)


def _one_line(text: str, encoding: str | None = "utf-8") -> str:
    """``text`` as one printable line: control characters as escapes, characters ``encoding``
    cannot encode as backslash escapes, a non-UTF-8 file name's bytes as ``\\xff``.

    >>> print(_one_line("a\\nb\\x1b[31m.png"))
    a\\nb\\x1b[31m.png
    """
    text = _CONTROL.sub(lambda m: repr(m.group())[1:-1], printable(text))
    encoding = encoding or "utf-8"
    try:
        return text.encode(encoding, "backslashreplace").decode(encoding, "replace")
    except LookupError:
        return text.encode("ascii", "backslashreplace").decode("ascii")


def _write_line(stream, text: str) -> None:
    stream.write(_one_line(text, getattr(stream, "encoding", None)) + "\n")
    stream.flush()


def printable(text) -> str:
    """``text`` with file-name bytes that are not UTF-8 shown as ``\\xff`` escapes."""
    try:
        return shown_path(str(text))
    except UnicodeEncodeError:  # a surrogate no file name decodes to: left to the backslash escapes
        return str(text)


def error_line(message: str) -> None:
    """``candidefit: error: MESSAGE`` as one line on stderr (:func:`stderr_line`)."""
    stderr_line(f"candidefit: error: {message}")


def warning_line(message: str) -> None:
    """``candidefit: warning: MESSAGE`` as one line on stderr (:func:`stderr_line`), in flag words (:func:`flagged`)."""
    stderr_line(f"candidefit: warning: {flagged(message)}")


def note_cold_kernels() -> None:
    """One stderr line when numba's cache lacks the fitting kernels (the first fit compiles them)."""
    from candidefit.fit.kernels import cache_is_cold

    if cache_is_cold():
        # measured cold (a fresh NUMBA_CACHE_DIR): 11-16 s of CPU time; wall 12-15 s idle, 27-28 s at load 6 on
        # 2 CPUs, 46-84 s reported on a busier machine (the figure of README and docs/guide.md)
        stderr_line("candidefit: compiling the fitting kernels into numba's cache (once; about 30 s, longer on a "
                    "busy machine)...")


def interruptible(tail: str = "the input in progress was not written"):
    """Decorator: SIGINT and SIGTERM end the command with one line (``..., TAIL``) and ``128 + signal``."""
    import signal

    from candidefit.util.signals import signal_of, signals_raise

    def stuck(signum: int) -> None:
        stderr_line(f"candidefit: interrupted ({signal.Signals(signum).name}) while blocked in a library call: "
                    "ended at once; the outputs written before are complete")

    def wrap(command):
        @functools.wraps(command)
        def run(*args, **kwargs):
            try:  # outside the block too: a signal while its handlers are restored is one as well
                with signals_raise(on_stuck=stuck):
                    return command(*args, **kwargs)
            except KeyboardInterrupt as exc:
                sig = signal_of(exc)
                if sig == signal.SIGINT:  # candidefit.cli.app.main prints its one line for 130
                    raise typer.Exit(130) from None
                stderr_line(f"candidefit: interrupted ({sig.name}): the outputs written are complete, {tail}")
                raise typer.Exit(128 + sig) from None

        return run

    return wrap


def output_kept_only_if_written(command):
    """Decorator: a folder ``output`` the command created stays only if something was written."""
    @functools.wraps(command)
    def run(*args, **kwargs):
        with output_folder(kwargs.get("output")):
            return command(*args, **kwargs)

    return run


def console():
    """A rich console on stdout (a pipe or file gets 200 columns: tables unsquashed)."""
    from rich.console import Console

    con = Console()
    return con if con.is_terminal else Console(width=200)


def table(title: str, headers: list, rows: list, caption: str | None = None):
    """A rich table: the first column left-aligned (file names escaped), the numbers right-aligned."""
    from rich.table import Table

    t = Table(title=printable(title), caption=caption)
    for i, h in enumerate(headers):
        t.add_column(h, justify="left" if i == 0 else "right", no_wrap=i == 0)
    for r in rows:
        t.add_row(*r)
    return t


class ProgressBar:
    """A rich progress bar on stderr as a ``progress(done, total)`` callback (``LABEL``, the bar,
    done/total, ``UNIT/s`` with ``unit``, the time elapsed, the time remaining with ``eta``), drawn
    from the first call until the ``with`` block ends.

    On a stderr that is not a terminal: plain lines (``LABEL: 40/200 (20%), 0:01:10 elapsed``) at
    each further 10% or after :attr:`PLAIN_EVERY_S`, never sooner than :attr:`PLAIN_MIN_S` after
    the previous one, and a last one at the end if any was printed. A call with another ``phase``
    ends the bar so far and starts one labelled ``LABEL: PHASE``."""

    PLAIN_EVERY_S = 30.0  #: plain lines: at most this long between two (seconds)
    PLAIN_MIN_S = 10.0  #: plain lines: at least this long between two, and before the first

    def __init__(self, label: str, unit: str | None = None, *, decimals: int = 1, eta: bool = False,
                 transient: bool = False, enabled: bool = True):
        self.label, self.unit, self.decimals = label, unit, decimals
        self.eta, self.transient, self.enabled = eta, transient, enabled
        self._p: Any = None
        self._task: Any = None
        self._plain: dict | None = None  # the plain lines' state: start, last line's time and tenth
        self._label = label
        self._phase: str | None = None

    def __call__(self, done: int, total: int | None, phase: str | None = None) -> None:
        if not self.enabled:
            return
        if phase != self._phase:  # the bar so far ends, the phase's starts
            self.__exit__()
            self._p = self._plain = None
            self.label, self._phase = f"{self._label}: {phase}" if phase else self._label, phase
        if self._p is None and self._plain is None:
            self._start(done, total)
        if self._plain is not None:
            self._plain_line(done, total)
        else:
            self._p.update(self._task, completed=done, total=total)

    def _plain_line(self, done: int, total: int | None, last: bool = False) -> None:
        """One plain progress line, when it is time for one (class docstring)."""
        import time

        st, now = self._plain, time.monotonic()
        assert st is not None
        st["done"], st["total"] = done, total
        tenth = 10 * done // total if total else -1
        since = now - st["last"]
        due = since >= self.PLAIN_EVERY_S or (tenth > st["tenth"] and since >= self.PLAIN_MIN_S)
        if (not st["lines"]) if last else not due:
            return
        elapsed = int(now - st["start"])
        pct = f" ({100 * done // total}%)" if total else ""
        count = f"{done}/{total}" if total else f"{done}"
        rate = f", {done / (now - st['start']):.{self.decimals}f} {self.unit}/s" if self.unit and now > st["start"] \
            else ""
        stderr_line(f"{self.label}: {count}{pct}{rate}, {elapsed // 3600}:{elapsed // 60 % 60:02d}:"
                    f"{elapsed % 60:02d} elapsed{' (done)' if last and total and done >= total else ''}")
        st.update(last=now, tenth=max(tenth, st["tenth"]), lines=st["lines"] + 1)

    def _start(self, done: int, total: int | None) -> None:
        from rich.console import Console

        console = Console(stderr=True)
        if not console.is_terminal:  # a log file: plain lines now and then (class docstring)
            import time

            now = time.monotonic()
            self._plain = {"start": now, "last": now, "tenth": 10 * done // total if total else 0, "lines": 0,
                           "done": done, "total": total}
            return
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            ProgressColumn,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )
        from rich.text import Text

        unit, decimals = self.unit, self.decimals

        class _Rate(ProgressColumn):
            def render(self, task):  # noqa: D401 - rich API
                speed = task.finished_speed or task.speed
                return Text(f"{speed:.{decimals}f} {unit}/s" if speed else f"-- {unit}/s")

        columns: list[Any] = [TextColumn(self.label), BarColumn(), MofNCompleteColumn()]
        if unit is not None:
            columns.append(_Rate())
        columns.append(TimeElapsedColumn())
        if self.eta:
            columns += [TextColumn("ETA"), TimeRemainingColumn()]
        self._p = Progress(*columns, console=console, transient=self.transient)
        self._p.start()
        self._task = self._p.add_task(self.label, total=total, completed=done)

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc) -> None:
        if self._p is not None:
            self._p.stop()
        if self._plain is not None:
            self._plain_line(self._plain["done"], self._plain["total"], last=True)


def _plain_help(param, ctx) -> None:
    """One parameter's ``--help`` entry plain (``FLOAT``, not Typer's ``<float>``), :data:`SCHEMES` filled."""
    if param.help and SCHEMES in param.help:
        from candidefit.fit.schemes import SCHEME_NAMES

        param.help = param.help.replace(SCHEMES, ", ".join(SCHEME_NAMES))
    if param.param_type_name == "argument":
        param.__class__ = _PlainArgument
    elif param.metavar is None:
        if getattr(param, "is_flag", False):
            param.metavar = ""
        else:
            label = param.display_type(ctx).strip("<>").removeprefix("list[").removesuffix("]")
            labels = [t.removesuffix(" range") for t in label.split(",")]
            param.metavar = " ".join(_METAVARS.get(t, t.upper()) for t in labels)


class _PlainArgument(typer.core.TyperArgument):
    """An argument whose help row shows its name only (``IMAGES...``), not Typer's ``<list[Path]>``."""

    def display_type_rich(self, ctx):  # noqa: D102 - Typer's API
        return None


class _PlainHelpParams:
    """The parameters of a command or group, plain (:func:`_plain_help`)."""

    def get_params(self, ctx):  # noqa: D102 - Click's API
        params = super().get_params(ctx)  # type: ignore[misc]
        for p in params:
            _plain_help(p, ctx)
        return params


class HelpCommand(_PlainHelpParams, typer.core.TyperCommand):
    """A command with a plain ``--help`` (:func:`_plain_help`)."""


class HelpGroup(_PlainHelpParams, typer.core.TyperGroup):
    """A command group with a plain ``--help`` (:func:`_plain_help`)."""


def refuse_old_spelling(old: str, new: str) -> NoReturn:
    """Refuse an old spelling of a command line: one error line naming the new one (exit 2, nothing run)."""
    from candidefit.errors import InputError

    raise InputError(f"'candidefit {old}' is now 'candidefit {new}'")


def old_spelling_group(old_spelling):
    """A :class:`HelpGroup` refusing the old spellings ``old_spelling(args, names)`` finds."""

    class OldSpellingGroup(HelpGroup):
        def parse_args(self, ctx, args):  # noqa: D102 - Click's API
            found = old_spelling(list(args), set(self.commands))
            if found is not None:
                refuse_old_spelling(*found)
            return super().parse_args(ctx, args)

    return OldSpellingGroup
