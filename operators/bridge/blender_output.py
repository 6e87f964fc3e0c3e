"""What Blender prints while the extension calls it: captured, sorted, and passed on.

A ``bpy.ops`` call made from Python prints its operator's reports on ``sys.stdout`` (the
bake operator's "Info: Baking map saved to internal image..." once per call), and what runs
inside it prints on the process's standard output, file descriptor 1: Blender's log (from
5.0 the CLOG records ``00:00.769  cycles           | WARNING Image file ... does not exist.``)
and, up to 4.5, the render's status lines (``Fra:1 Mem:12.36M ... | Initializing``). None of
that reaches the window manager's reports (the Info log): the call holds its reports and
frees them once printed.

:func:`capture` takes both around such a call: ``sys.stdout`` is swapped for a writer into a
temporary file and file descriptor 1 is pointed at the same file (C's buffered output is
flushed before and after), then both are put back, on every exit, also on an exception or an
interruption. :func:`sort_output` then sorts what was printed: reports and log records of
the info level and below, and the status lines, are dropped; those of the warning and error
levels are kept as :class:`Note` records, for the caller to turn into the bake's warnings;
everything else (a handler's own ``print``, anything not Blender's) is written on to
``sys.stdout`` as it was.
"""

import contextlib
import ctypes
import functools
import io
import os
import re
import signal
import sys
import tempfile
from dataclasses import dataclass

# the report types of Blender's BKE_report_type_str, by how they are sorted
_REPORT_DROPPED = ("Debug", "Info", "Operator", "Property")
_REPORT_WARNING = ("Warning",)
_REPORT_ERROR = ("Error", "Invalid Input Error", "Invalid Context Error", "Out Of Memory Error")
_REPORT = re.compile(r"^(?P<type>{}): (?P<message>.*)$".format(
    "|".join(map(re.escape, _REPORT_DROPPED + _REPORT_WARNING + _REPORT_ERROR))))
# a CLOG record (Blender 5.0 on): an optional timestamp ("MM:SS.mmm  " or "HH:MM:SS.mmm  ") and
# memory ("12M   "), the logger's name padded to 16 columns and a space, "| ", the level
# (none for info), the message; its further lines are indented to the "|"
_CLOG = re.compile(r"^(?:(?:\d+:)?\d\d:\d\d\.\d{3}\s+)?(?:\d+M\s+)?(?P<field>(?P<logger>[A-Za-z_][\w.]*) +)"
                   r"\| (?:(?P<level>FATAL|ERROR|WARNING|INFO|DEBUG|TRACE) )?(?P<message>.*)$")
_CLOG_FIELD = 17
_CLOG_CONTINUED = re.compile(r"^ +\| ")
_CLOG_LEVEL = {"FATAL": "error", "ERROR": "error", "WARNING": "warning"}
# the render's status line, which background Blender printed up to 4.5
_STATUS = re.compile(r"^Fra:\d+ Mem:")
# colours CLOG adds when standard output was a terminal at start-up
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


@dataclass(frozen=True)
class Note:
    """One warning or error Blender printed: ``level`` 'warning' or 'error', ``source``
    'Cycles' or 'Blender', and the message (one line)."""

    level: str
    source: str
    message: str


class Captured:
    """What :func:`capture` took: ``notes``, the :class:`Note` records in the order printed
    (filled in when the capture ends)."""

    def __init__(self):
        self.notes = []


def sort_output(text):
    """Sort ``text`` (str) that Blender printed: returns ``(passed, notes)``, the lines (str,
    without their newline) that are not Blender's reports, log records or status lines, and
    the :class:`Note` records of the warnings and errors among them."""
    passed, notes = [], []
    in_record = False
    for raw in text.splitlines():
        line = _ANSI.sub("", raw)
        if in_record and _CLOG_CONTINUED.match(line):
            continue  # a log record's further line (its source location, or more message)
        in_record = False
        report = _REPORT.match(line)
        record = _CLOG.match(line)
        if report is not None:
            kind = report["type"]
            if kind not in _REPORT_DROPPED:
                notes.append(Note("warning" if kind in _REPORT_WARNING else "error", "Blender",
                                  report["message"].strip()))
        elif record is not None and len(record["field"]) >= _CLOG_FIELD:
            in_record = True
            level = _CLOG_LEVEL.get(record["level"] or "INFO")
            if level is not None:
                source = "Cycles" if record["logger"].split(".")[0] == "cycles" else "Blender"
                notes.append(Note(level, source, record["message"].strip()))
        elif not _STATUS.match(line):
            passed.append(raw)
    return passed, notes


@functools.cache
def _c_library():
    return ctypes.CDLL("ucrtbase") if os.name == "nt" else ctypes.CDLL(None)


def _c_flush():
    """Flush C's buffered standard streams (what Blender printed with printf)."""
    try:
        _c_library().fflush(None)
    except (OSError, AttributeError):
        pass


@contextlib.contextmanager
def _uninterrupted():
    """Ctrl+C held back meanwhile (where signals can be blocked), so that putting standard
    output back is not cut short: the interruption comes once it is back."""
    block = getattr(signal, "pthread_sigmask", None)
    if block is None:
        yield
        return
    before = block(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        block(signal.SIG_SETMASK, before)


def _flush(stream):
    if stream is not None:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            stream.flush()


@contextlib.contextmanager
def capture():
    """Capture what Blender prints in the ``with`` block (see the module docstring); yields
    a :class:`Captured` whose ``notes`` are filled in at the block's end. The lines that are
    not Blender's are written on to ``sys.stdout`` then, also when the block raises."""
    captured = Captured()
    saved_stream = sys.stdout
    _flush(saved_stream)
    _c_flush()
    with tempfile.TemporaryFile() as store:
        try:
            saved_fd = os.dup(1)
        except OSError:  # no standard output (a Windows program without a console)
            saved_fd = None
        writer = io.TextIOWrapper(io.FileIO(os.dup(store.fileno()), "w"), encoding="utf-8",
                                  errors="replace", write_through=True)
        try:
            if saved_fd is not None:
                os.dup2(store.fileno(), 1)
            sys.stdout = writer
            yield captured
        finally:
            with _uninterrupted():
                _flush(writer)
                _c_flush()
                sys.stdout = saved_stream
                if saved_fd is not None:
                    os.dup2(saved_fd, 1)
                    os.close(saved_fd)
                writer.close()
            store.seek(0)
            passed, captured.notes = sort_output(store.read().decode("utf-8", errors="replace"))
            if passed and saved_stream is not None:
                saved_stream.write("".join(line + "\n" for line in passed))
                _flush(saved_stream)
