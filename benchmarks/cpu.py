"""CPU time of the processes of a benchmark run, read from ``/proc`` (Linux).

The service's throughput on a loaded machine says little; the CPU time each process spends
per job does not depend on how many other programs wait for a core. :class:`CpuMeter`
takes a snapshot of named groups of processes (a process with its descendants, the
PostgreSQL backends of one database) and reports the difference between two snapshots.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

_TICK = os.sysconf("SC_CLK_TCK")


def _stat(pid: int) -> tuple[int, float] | None:
    """(parent pid, CPU seconds of the process itself, user + system), or None when it is gone."""
    try:
        raw = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = raw[raw.rindex(")") + 2:].split()  # after "pid (comm) "
    return int(fields[1]), (int(fields[11]) + int(fields[12])) / _TICK


def _processes() -> dict[int, tuple[int, float]]:
    out = {}
    for entry in os.scandir("/proc"):
        if entry.name.isdigit() and (st := _stat(int(entry.name))) is not None:
            out[int(entry.name)] = st
    return out


def descendants(root: int, table: dict[int, tuple[int, float]] | None = None) -> list[int]:
    """The pids of ``root``'s descendants (children, their children, ...)."""
    table = _processes() if table is None else table
    children: dict[int, list[int]] = {}
    for pid, (ppid, _) in table.items():
        children.setdefault(ppid, []).append(pid)
    out, todo = [], list(children.get(root, []))
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo.extend(children.get(pid, []))
    return out


def postgres_backends(database: str) -> list[int]:
    """The pids of the PostgreSQL backends connected to ``database`` (their title names it)."""
    out = []
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            title = Path(f"/proc/{entry.name}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if title.startswith("postgres: ") and f" {database} " in title:
            out.append(int(entry.name))
    return out


def processes_named(name: str) -> list[int]:
    """The pids whose command name (``/proc/<pid>/comm``) is ``name``, e.g. RabbitMQ's ``beam.smp``."""
    out = []
    for entry in os.scandir("/proc"):
        if entry.name.isdigit():
            try:
                if Path(f"/proc/{entry.name}/comm").read_text().strip() == name:
                    out.append(int(entry.name))
            except OSError:
                continue
    return out


class CpuMeter:
    """CPU seconds per named group of processes between two snapshots.

    A group is a function returning the pids it has now; a process that starts in between
    counts from zero, one that ends in between is lost (the groups here are long-lived:
    servers, pool processes, pooled database connections).
    """

    def __init__(self) -> None:
        self.groups: dict[str, Callable[[], list[int]]] = {}

    def add_tree(self, label: str, root: int, *, itself: bool = True, children: bool = True) -> None:
        """``root`` (with ``itself``) and its descendants (with ``children``) as ``label``."""
        self.groups[label] = lambda: ([root] if itself else []) + (descendants(root) if children else [])

    def add(self, label: str, pids: Callable[[], list[int]]) -> None:
        self.groups[label] = pids

    def snapshot(self) -> dict[str, dict[int, float]]:
        """CPU seconds so far of every process of every group."""
        table = _processes()
        return {label: {pid: table[pid][1] for pid in group() if pid in table}
                for label, group in self.groups.items()}

    @staticmethod
    def between(before: dict[str, dict[int, float]], after: dict[str, dict[int, float]]) -> dict[str, float]:
        """CPU seconds per group from one snapshot to a later one."""
        return {label: sum(t - before.get(label, {}).get(pid, 0.0) for pid, t in procs.items())
                for label, procs in after.items()}
