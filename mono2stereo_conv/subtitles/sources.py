"""Every text subtitle track of an input: its streams and the sidecar files beside it, as pysubs2 documents.

Streams (SubRip, ASS/SSA, WebVTT, mov_text) are demuxed and decoded with PyAV: FFmpeg's decoders turn every text
codec into ASS dialogue lines and give the header (styles, play resolution) their renderer uses, so a track reads
as FFmpeg's ``subtitles`` filter draws it; pysubs2 parses the assembled document. Sidecars ``<stem>[.LANG][.FLAG...]
.{srt,ass,ssa,vtt}`` are read the same way (PyAV's demuxers and decoders). Times are seconds of the *output*
timeline (the source's timeline start subtracted, as the join shifts every stream). Bitmap streams (PGS, DVD,
DVB) are not text: they are listed in ``SubtitleSources.bitmaps`` and copied as they are.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import av
import pycountry
import pysubs2

from ..io.reader import open_container
from ..io.source_meta import timeline_start

TEXT_CODECS = ("ass", "ssa", "subrip", "srt", "webvtt", "mov_text", "text")
SIDECAR_SUFFIXES = (".srt", ".ass", ".ssa", ".vtt")
_EVENTS_FORMAT = "Format: Layer, Start, End, Style, Name, MarginL, MarginR, MarginV, Effect, Text"
_FLAGS = {"forced": "forced", "default": "default", "sdh": "hearing_impaired", "cc": "hearing_impaired",
          "hi": "hearing_impaired"}


@dataclass
class SubtitleTrack:
    """One text subtitle track.

    Attributes:
        doc: the document (styles, play resolution, events; event times in ms of the output timeline).
        origin: ``"stream:N"`` (stream index N of the input) or the sidecar's path.
        language: ISO 639-2/B code ("eng", "fre") or "" when unknown.
        title: the stream's title (sidecars: none).
        dispositions: FFmpeg disposition names ("default", "forced", "hearing_impaired").
        stream_index: the input stream it replaces (None: a sidecar).
    """

    doc: pysubs2.SSAFile
    origin: str
    language: str = ""
    title: str = ""
    dispositions: tuple[str, ...] = ()
    stream_index: int | None = None


@dataclass
class SubtitleSources:
    tracks: list[SubtitleTrack] = field(default_factory=list)
    bitmaps: list[int] = field(default_factory=list)  # stream indices of bitmap subtitles (copied)
    offset: float = 0.0  # the source's timeline start (s): frame times minus this are output times
    warnings: list[str] = field(default_factory=list)


def read_sources(path: str | Path, *, sidecars: bool = True) -> SubtitleSources:
    """The text subtitle tracks of the video file ``path`` (its streams, then its sidecar files, sorted)."""
    path = Path(path)
    found = SubtitleSources()
    with open_container(str(path)) as c:
        offset = timeline_start(c)
        found.offset = float(offset)
        # codec_context None: a codec this FFmpeg build does not know (the join copies or drops it)
        text = [s for s in c.streams.subtitles if getattr(s.codec_context, "name", None) in TEXT_CODECS]
        found.bitmaps = [s.index for s in c.streams.subtitles if s not in text]
        docs, failed = _decode_streams(c, text, offset)
        for index, why in failed.items():
            found.warnings.append(f"subtitle stream #{index} cannot be decoded ({why}): copied as it is")
        for s in (s for s in text if s.index in docs):
            doc = docs[s.index]
            found.tracks.append(SubtitleTrack(doc, f"stream:{s.index}", _language(s.metadata.get("language", "")),
                                              s.metadata.get("title", ""), _dispositions(s.disposition), s.index))
    if sidecars:
        for side in sidecar_files(path):
            try:
                found.tracks.append(read_sidecar(side, path.stem))
            except (av.error.FFmpegError, OSError, ValueError, StopIteration) as exc:
                found.warnings.append(f"{side}: not a subtitle file FFmpeg reads ({exc}): skipped")
    return found


def sidecar_files(video: Path) -> list[Path]:
    """Files next to ``video`` named ``<stem>.srt`` or ``<stem>.<tags>.srt`` (also .ass, .ssa, .vtt)."""
    folder = video.parent if str(video.parent) else Path(".")
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in SIDECAR_SUFFIXES
                  and (p.stem == video.stem or p.name.startswith(video.stem + ".")))


def read_sidecar(side: Path, video_stem: str) -> SubtitleTrack:
    """A sidecar file; its language and flags from the name, as Kodi, Plex and Jellyfin read it."""
    tags = side.name[len(video_stem):-len(side.suffix)].strip(".").split(".") if side.stem != video_stem else []
    language, dispositions, title = "", [], []
    for tag in (t for t in tags if t):
        if tag.lower() in _FLAGS:
            dispositions.append(_FLAGS[tag.lower()])
        elif not language and _language(tag):
            language = _language(tag)
        else:
            title.append(tag)
    with open_container(str(side)) as c:
        stream = c.streams.subtitles[0]
        docs, failed = _decode_streams(c, [stream], Fraction(0))
        if failed:
            raise ValueError(failed[stream.index])
        doc = docs[stream.index]
    return SubtitleTrack(doc, str(side), language, ".".join(title), tuple(dict.fromkeys(dispositions)))


def _language(code: str) -> str:
    """ISO 639-2/B for a 2- or 3-letter code ("en" -> "eng", "fr"/"fra" -> "fre"), "" if not a language."""
    code = code.lower()
    if code in ("", "und"):
        return ""
    lang = None
    if len(code) == 2:
        lang = pycountry.languages.get(alpha_2=code)
    elif len(code) == 3:
        lang = pycountry.languages.get(alpha_3=code) or pycountry.languages.get(bibliographic=code)
    if lang is None or not hasattr(lang, "alpha_3"):
        return ""
    return getattr(lang, "bibliographic", lang.alpha_3)


def _dispositions(disposition) -> tuple[str, ...]:
    names = ("default", "forced", "hearing_impaired")
    return tuple(n for n in names if disposition & getattr(av.stream.Disposition, n))


def _decode_streams(c, streams: list, offset: Fraction) -> tuple[dict[int, pysubs2.SSAFile], dict[int, str]]:
    """Decode text streams (one pass over the file) into documents: FFmpeg's header, and each packet's dialogue
    lines at its time. Returns the documents and, for the streams that do not decode, why."""
    lines: dict[int, list[str]] = {s.index: [] for s in streams}
    times: dict[int, list[tuple[int, int]]] = {s.index: [] for s in streams}
    failed: dict[int, str] = {}
    if streams:
        for packet in c.demux(streams):
            if not packet.size or packet.pts is None or packet.stream.index in failed:
                continue
            start = packet.pts * packet.time_base - offset
            end = start + (packet.duration or 0) * packet.time_base
            try:
                subs = packet.decode()
            except (av.error.FFmpegError, UnicodeDecodeError) as exc:
                failed[packet.stream.index] = str(exc)
                continue
            for sub in subs:
                for rect in getattr(sub, "rects", [sub]):
                    ass = getattr(rect, "ass", b"")
                    if ass:
                        # "ReadOrder,Layer,Style,Name,MarginL,MarginR,MarginV,Effect,Text" (FFmpeg's rect format)
                        _, layer, rest = ass.decode("utf-8", "replace").split(",", 2)
                        lines[packet.stream.index].append(f"Dialogue: {layer},0:00:00.00,0:00:00.00,{rest}")
                        times[packet.stream.index].append((round(start * 1000), round(end * 1000)))
    docs = {}
    for s in (s for s in streams if s.index not in failed):
        try:
            docs[s.index] = _document(s, lines[s.index], times[s.index])
        except ValueError as exc:
            failed[s.index] = str(exc)
    return docs, failed


def _document(stream, lines: list[str], times: list[tuple[int, int]]) -> pysubs2.SSAFile:
    header = bytes(stream.codec_context.subtitle_header or _default_header(stream)).decode("utf-8", "replace")
    header = header.split("[Events]")[0].rstrip() + "\n\n[Events]\n" + _EVENTS_FORMAT + "\n"
    doc = pysubs2.SSAFile.from_string(header + "\n".join(lines) + "\n", format_="ass")
    if len(doc.events) != len(times):
        raise ValueError(f"stream #{stream.index}: {len(times)} subtitle lines decode but {len(doc.events)} parse")
    for event, (start, end) in zip(doc.events, times, strict=True):  # milliseconds, as the packets time them
        event.start, event.end = start, end
    return doc


def _default_header(stream) -> bytes:
    """The header of a stream whose decoder was never opened (no packet): its extradata, or none."""
    return bytes(stream.codec_context.extradata or b"")
