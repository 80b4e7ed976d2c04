"""Per-shot grading: the ``--shots FILE`` overrides (TOML or CSV) and which of them applies to a frame.

A TOML file holds ``[[shot]]`` tables; a CSV file one row per entry with the same column names. Each entry names a
shot number (``shot = 2``, 1 = the first shot, as ``m2s analyze`` numbers them) or a time range in seconds
(``start = 12.5``, ``end = 14``), and any of ``convergence``, ``strength``, ``parallax_front``,
``parallax_behind``, ``floating_window`` and ``2d``. Where several entries match a frame, later ones win key by
key. The entries become ``ConvertConfig.grading``, so they are hashed with the settings (the resume manifest).
"""

from __future__ import annotations

import csv
import dataclasses
import tomllib
from pathlib import Path

from .config import GradingConfig, ShotOverride
from .errors import ConfigError

KEYS = ("shot", "start", "end", "convergence", "strength", "parallax_front", "parallax_behind", "floating_window", "2d")
_FLOATS = ("start", "end", "strength", "parallax_front", "parallax_behind")


def _entry(raw: dict, where: str) -> ShotOverride:
    unknown = sorted(set(raw) - set(KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(KEYS)})")
    values = {("two_d" if k == "2d" else k): v for k, v in raw.items()}
    convergence = values.get("convergence")
    if convergence is not None and convergence != "auto" and not isinstance(convergence, (int, float)):
        raise ConfigError(f"{where}: convergence must be 'auto' or a number in [0, 1], got {convergence!r}")
    if isinstance(convergence, (int, float)) and not 0 <= convergence <= 1:
        raise ConfigError(f"{where}: convergence must be in [0, 1], got {convergence!r}")
    if convergence is not None and convergence != "auto":
        values["convergence"] = float(convergence)
    try:
        return ShotOverride(**{k: float(v) if k in _FLOATS and isinstance(v, int) else v for k, v in values.items()})
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _csv_value(key: str, text: str):
    text = text.strip()
    if text == "":
        return None
    if key == "2d":
        if text.lower() not in ("true", "false", "1", "0", "yes", "no"):
            raise ConfigError(f"2d must be true or false, got {text!r}")
        return text.lower() in ("true", "1", "yes")
    if key == "shot":
        return int(text)
    if key in ("floating_window",) or (key == "convergence" and text == "auto"):
        return text
    return float(text)


def load_shots(path: str | Path) -> GradingConfig:
    """The overrides of a ``.toml`` or ``.csv`` shots file; a clear ConfigError for anything wrong in it."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such shots file")
    if path.suffix.lower() == ".toml":
        try:
            table = tomllib.loads(path.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: not valid TOML: {exc}") from None
        rows = table.get("shot", [])
        if set(table) - {"shot"} or not isinstance(rows, list):
            raise ConfigError(f"{path}: a shots file holds [[shot]] tables only")
        return GradingConfig(tuple(_entry(r, f"{path} entry {i + 1}") for i, r in enumerate(rows)))
    if path.suffix.lower() == ".csv":
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            entries = []
            for line, row in enumerate(reader, start=2):
                try:
                    raw = {k.strip(): _csv_value(k.strip(), v or "") for k, v in row.items() if k is not None}
                except (ValueError, ConfigError) as exc:
                    raise ConfigError(f"{path} line {line}: {exc}") from None
                entries.append(_entry({k: v for k, v in raw.items() if v is not None}, f"{path} line {line}"))
        return GradingConfig(tuple(entries))
    raise ConfigError(f"{path}: a shots file is .toml or .csv")


class Grading:
    """Which override applies to a frame: ``entry(shot, time_s)`` with the 0-based shot of the shot detector."""

    def __init__(self, grading: GradingConfig):
        self.overrides = grading.overrides

    def __bool__(self) -> bool:
        return bool(self.overrides)

    def entry(self, shot: int, time_s: float) -> ShotOverride | None:
        """The merged entry of every override matching shot ``shot`` (0-based) or time ``time_s``; None if none."""
        found: dict = {}
        for item in self.overrides:
            if item.shot == shot + 1 or (item.shot is None and item.start <= time_s < item.end):
                found.update({f.name: getattr(item, f.name) for f in dataclasses.fields(item)
                              if f.name not in ("shot", "start", "end") and getattr(item, f.name) not in (None, False)})
        return ShotOverride(shot=shot + 1, **found) if found else None


def frame_time(frame, fps: float | None) -> float:
    """A frame's presentation time in seconds (its index at ``fps``, or 24, without a time stamp)."""
    return float(frame.exact_time) if frame.exact_time is not None else frame.index / (fps or 24.0)


def _touches(item: ShotOverride, shot: int, span: tuple[float, float]) -> bool:
    """Whether ``item`` applies to some frame of ``shot`` (1-based), whose frames lie within ``span`` seconds."""
    return item.shot == shot if item.shot is not None else item.start <= span[1] and span[0] < item.end


def regraded_segments(segments: list[dict], spans: dict[str, list[float]], before: GradingConfig,
                      after: GradingConfig) -> tuple[list[dict], list[int]]:
    """The finished segments (manifest entries with ``shots``) that a change of the grading from ``before`` to
    ``after`` leaves as they are: none of their shots has a different list of entries touching it. ``spans``:
    {shot: [first time, last time]} of every frame converted so far (the last shot reaches to the end of the
    film). A shot's stages reset at its cuts, so an entry changes its whole shot and nothing else (a time-range
    entry its whole shot too: the rate limits ramp within the shot). Segments without ``shots`` are not kept.
    Returns (the kept segments, the changed shots numbered from 1)."""
    last = max((int(shot) for shot in spans), default=-1)
    film = {int(shot): (first, float("inf") if int(shot) == last else end) for shot, (first, end) in spans.items()}

    def entries(grading: GradingConfig, shot: int) -> list[ShotOverride]:
        return [item for item in grading.overrides if _touches(item, shot + 1, film[shot])]

    changed = {shot for shot in film if entries(before, shot) != entries(after, shot)}
    kept = [seg for seg in segments if "shots" in seg and not {s for s, _, _ in seg["shots"]} & changed]
    return kept, sorted(shot + 1 for shot in changed)


def merge_spans(spans: dict[str, list[float]], shots: list[list]) -> dict[str, list[float]]:
    """``spans`` ({shot: [first, last]} seconds, JSON keys) widened by a segment's ``shots`` entries."""
    out = {k: list(v) for k, v in spans.items()}
    for shot, first, last in shots:
        span = out.setdefault(str(shot), [first, last])
        span[0], span[1] = min(span[0], first), max(span[1], last)
    return out


def shot_spans(frames: list[tuple[int, int, float]]) -> list[list]:
    """[[shot, first time, last time], ...] of (index, shot, time) frame entries, in order."""
    spans: list[list] = []
    for _, shot, time_s in frames:
        if spans and spans[-1][0] == shot:
            spans[-1][2] = time_s
        else:
            spans.append([shot, time_s, time_s])
    return spans
