"""Pushing a sequence of scans into a map: in batches, with a progress bar, resuming where it
stopped.

The frame ids the server has acknowledged are appended to a state file after each batch, so a
push that is stopped (Ctrl-C, a lost link) and started again skips them. The server is
idempotent by frame id, so a batch sent twice (acknowledged, but killed before the state file
was written) changes nothing. A push into an empty map (created now, or deleted and created
again since) starts a new state file: the ids kept from the map that was would otherwise be
skipped.
"""

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from .client import Client, ItdnetError, Scan


@dataclass
class PushReport:
    added: int = 0
    unchanged: int = 0
    skipped: int = 0  # acknowledged by an earlier push (the state file)
    dropped_points: int = 0


def ensure_map(client: Client, map_id: str, options: dict) -> tuple[dict, bool]:
    """The map's description, creating it with `options` (`Client.create_map`'s) unless it
    exists; and whether it was created."""
    try:
        return client.map(map_id), False
    except ItdnetError as e:
        if e.status != 404:
            raise
    return client.create_map(map_id, **options), True


def push(
    client: Client,
    map_id: str,
    scans: Iterable[Scan],
    total: int | None = None,
    state: Path | None = None,
    batch: int = 16,
    fresh: bool = False,
    progress: bool = True,
) -> PushReport:
    """Uploads `scans` to the map `map_id` in batches of `batch`. `state` keeps the
    acknowledged frame ids across runs; `fresh` empties it first (an empty map)."""
    if batch < 1:
        raise ValueError(f"a batch is at least 1 scan, not {batch}")
    done: set[str] = set()
    if state is not None:
        if fresh:
            state.unlink(missing_ok=True)
        elif state.is_file():
            done = set(state.read_text().splitlines())
    report = PushReport()
    pending: list[Scan] = []
    bar = tqdm(total=total, unit="scan", desc=f"push {map_id}", disable=not progress)

    def send() -> None:
        answer = client.upload_batch(map_id, pending)
        report.added += answer["added"]
        report.unchanged += answer["unchanged"]
        report.dropped_points += answer.get("dropped_points", 0)
        if state is not None:
            with state.open("a") as f:
                f.write("".join(s.frame_id + "\n" for s in pending))
        bar.update(len(pending))
        bar.set_postfix(added=report.added, unchanged=report.unchanged, refresh=False)
        pending.clear()

    with bar:
        for scan in scans:
            if scan.frame_id in done:
                report.skipped += 1
                bar.update(1)
                continue
            pending.append(scan)
            if len(pending) == batch:
                send()
        if pending:
            send()
    return report
