"""The subtitle side of a conversion: which mode applies, the per-frame probe the segments record, and at the
join the ASS tracks that replace the source's text streams.

Data flow (README "Subtitles in 3D"): while encoding, :func:`make_probe` gives each frame's record (the
largest disparity under each event shown), which the segment writer stores beside the segment
(:func:`records_path`), so a resumed or clustered conversion has every frame's record exactly once. The join
reads them back (:func:`join_plan`), gives each event one depth and muxes one ASS track per text track.
"""

from __future__ import annotations

import io
import json
from collections.abc import Sequence
from pathlib import Path

import av
import pysubs2

from ..config import ConvertConfig
from ..io.join import JoinSubtitles, OutputTrack
from ..io.segments import records_path
from .placement import Box, SubtitleProbe, depth_over, event_box, event_depths
from .sources import SubtitleSources, SubtitleTrack, read_sources
from .stereo import eye_frames, stereo_document

PACKED = ("sbs-full", "sbs-half", "tb-full", "tb-half")


def resolve_mode(cfg: ConvertConfig, container: str) -> tuple[str, str | None]:
    """The mode that applies ("3d", "copy" or "none") and a notice when an asked-for 3d cannot be written."""
    mode, layout = cfg.subtitles.mode, cfg.output.layout
    if mode in ("copy", "none"):
        return mode, None
    if layout not in PACKED:
        why = f"layout {layout} shows each eye whole (README: Subtitles in 3D)"
    elif container != "matroska":
        why = (f"{container} cannot carry positioned text subtitles (use .mkv for 3D subtitles; burning them in is "
               "not implemented)")
    else:
        return "3d", None
    return "copy", (f"subtitles copied as they are: {why}" if mode == "3d" else None)


def make_probe(source: str | None, cfg: ConvertConfig, container: str) -> SubtitleProbe | None:
    """The per-frame recorder for a conversion, or None when nothing needs it (no 3d text subtitles, or a fixed
    depth): a source without subtitles costs nothing per frame."""
    if source is None or resolve_mode(cfg, container)[0] != "3d" or cfg.subtitles.depth != "auto":
        return None
    found = read_sources(source)
    if not found.tracks:
        return None
    return SubtitleProbe([t.doc for t in found.tracks], found.offset)


def join_plan(source: str | None, segments: Sequence[Path], cfg: ConvertConfig, container: str,
              packed: tuple[int, int]) -> JoinSubtitles:
    """The subtitle tracks of the output; ``packed``: the encoded picture's size (an odd packed size is padded by
    one pixel: the eyes are placed within 1 px)."""
    mode, notice = resolve_mode(cfg, container)
    plan = JoinSubtitles(drop_all=mode == "none", warnings=[notice] if notice else [])
    if mode != "3d" or source is None:
        return plan
    found = read_sources(source)
    plan.warnings += found.warnings
    seen = read_records(segments)
    eye = _eye_size(cfg.output.layout, packed)
    eyes = eye_frames(cfg.output.layout, eye, packed)
    s = cfg.subtitles
    for number, track in enumerate(found.tracks):
        depths = event_depths(track.doc, number, seen, eye[0], mode=s.depth, margin_pct=s.margin_pct,
                              front_pct=cfg.stereo.parallax_front_pct, step_pct=s.step_pct)
        doc = stereo_document(track.doc, depths, eyes, packed, cfg.stereo.symmetric)
        plan.tracks.append(_output_track(doc, track))
        if track.stream_index is not None:
            plan.drop.add(track.stream_index)
    return plan


def shown_at(source: str, t: float, disparity, cfg: ConvertConfig) -> list[tuple[str, Box, float]]:
    """(plain text, box, disparity) of the events shown at ``t`` s (output timeline) in the track a player picks
    first (forced, else default, else the first), placed from this one frame's ``disparity`` (``m2s preview``)."""
    found = read_sources(source)
    if not found.tracks:
        return []
    track = min(found.tracks, key=lambda tr: ("forced" not in tr.dispositions, "default" not in tr.dispositions))
    eye = (int(disparity.shape[1]), int(disparity.shape[0]))
    s, ms = cfg.subtitles, t * 1000
    out = []
    for event in (e for e in track.doc.events if not e.is_comment and e.start <= ms < e.end):
        box = event_box(track.doc, event, eye)
        under = float(disparity[box.y0:box.y1, box.x0:box.x1].max()) if box.x1 > box.x0 and box.y1 > box.y0 else None
        d = depth_over(under, eye[0], mode=s.depth, margin_pct=s.margin_pct, front_pct=cfg.stereo.parallax_front_pct)
        out.append((event.plaintext, box, d))
    return out


def read_records(segments: Sequence[Path]) -> dict[str, float]:
    """The largest disparity under each event over every recorded frame of ``segments``."""
    seen: dict[str, float] = {}
    for seg in segments:
        try:
            frames = json.loads(records_path(seg).read_text(encoding="utf-8"))
        except FileNotFoundError:
            continue  # no event was shown in this segment
        for record in frames.values():
            for key, value in record.items():
                seen[key] = max(value, seen.get(key, value))
    return seen


def _eye_size(layout: str, packed: tuple[int, int]) -> tuple[int, int]:
    """The eye's size in source pixels (half layouts: the packed size, the width of an odd source is 1 less)."""
    w, h = packed
    return {"sbs-full": (w // 2, h), "tb-full": (w, h // 2)}.get(layout, (w, h))


def _output_track(doc: pysubs2.SSAFile, track: SubtitleTrack) -> OutputTrack:
    """``doc`` as Matroska ASS packets: PyAV's ASS demuxer makes the block payloads (with their ReadOrder), the
    times are the events' exact milliseconds."""
    text = doc.to_string("ass")
    head, events = text.split("[Events]", 1)
    header = (head + "[Events]\n" + events.lstrip().splitlines()[0] + "\n").encode()  # with the Format line
    shown = [e for e in doc.events if not e.is_comment]
    packets = []
    with av.open(io.BytesIO(text.encode()), format="ass") as c:
        for pkt in c.demux(c.streams.subtitles[0]):
            if pkt.size:
                payload = bytes(pkt)
                event = shown[int(payload.split(b",", 1)[0])]
                packets.append((event.start, event.end - event.start, payload))
    packets.sort(key=lambda p: (p[0], int(p[2].split(b",", 1)[0])))
    metadata = {k: v for k, v in (("language", track.language), ("title", track.title)) if v}
    return OutputTrack(header, packets, metadata, track.dispositions)


__all__ = ["JoinSubtitles", "OutputTrack", "SubtitleSources", "join_plan", "make_probe", "records_path",
           "resolve_mode"]
