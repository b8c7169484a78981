"""What every part of the sweep shares: its two errors and the helpers that name values in messages."""
import difflib
import os

from ..errors import DetubeError


class SweepError(DetubeError, ValueError):
    """A sweep file, results folder or scheduler that cannot be used (bad input: exit status 2); the message names
    the file, key and value."""


class SweepInterrupted(DetubeError):
    """The sweep was stopped (Ctrl-C); the results so far are written and a rerun with the same folder completes it."""


def nearest(name, known):
    """'; did you mean X?' for the closest of ``known`` to ``name``, else '; known: ...' (for error messages)."""
    close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.5)
    return f"; did you mean {close[0]!r}?" if close else f"; known: {', '.join(sorted(known))}"


def one_line(exc):
    """The first line of an exception's message (at most 500 characters), prefixed by its type unless it is one of
    detube's own errors (which name their value already)."""
    msg = str(exc).strip().splitlines()
    text = msg[0] if msg else ""
    if not isinstance(exc, DetubeError):
        text = f"{type(exc).__name__}: {text}"
    return text[:500]


def pick(d, dotted):
    """The value at a dotted key of a nested dict, None where a level is missing or null."""
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return None
        d = d[part]
    return d


def flatten(table, prefix=""):
    """Dotted keys of a TOML table; a table with 'from' or 'to' is a range (a leaf)."""
    out = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and not ({"from", "to"} & set(v)):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def describe(p, names):
    """'a = 1, b = 2.5' for the parameters ``names`` of the case ``p`` (how messages and figure titles name a case)."""
    return ", ".join(f"{k} = {p[k]:.6g}" if isinstance(p[k], float) else f"{k} = {p[k]}" for k in names if k in p)


def numeric(cases, name):
    """Whether parameter ``name`` is a number (not a bool) in every case."""
    return all(isinstance(c.get(name), (int, float)) and not isinstance(c.get(name), bool) for c in cases)


def resident_mb():
    """This process's resident memory (RSS) now, in MB (2**20 bytes), from /proc/self/statm; None where there is no
    /proc (not Linux). A read of one small file: cheap enough to take after every case."""
    try:
        with open("/proc/self/statm", "rb") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, AttributeError, IndexError, ValueError):
        return None
