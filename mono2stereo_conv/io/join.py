"""Joining the finished segments with the source's audio and subtitles into the final output file(s).

The join is a remux: the video packets of all segments, in order, interleaved by time with every audio and
subtitle packet of the source, copied packet for packet (a stream the container cannot hold is transcoded, for
audio, or reported and dropped, for subtitles), and the tracks a :class:`JoinSubtitles` adds (3D subtitles, in
place of the source's text streams). The result is written under a ``.NAME.partial`` name and
renamed only when complete, so a file under the final name is always whole.

What the output keeps of the source: global tags, chapters, each copied stream's tags (language, title) and
dispositions (default, forced, ...), cover art (attached pictures) and, in Matroska, attachments (the fonts of
ASS subtitles). Timing: every stream is shifted by the same offset so that the output starts at 0 (A/V sync
is kept); audio packets that the source's edit list cuts away are dropped, except the one packet of decoder
pre-roll. Video keeps the encoder's exact timestamps (see :func:`.segments.timestamps_path`), and MP4/MOV keep
its time base, so 24000/1001 fps stays exact.

Stereo metadata: Matroska ``stereo_mode`` on the video track; for MP4 the segments carry the tag, PyAV turns it
into stereo side data on demux, and the mov muxer (``strict=unofficial``) writes ``st3d`` (``.mov``: Apple's
``vexu`` box only).
"""

from __future__ import annotations

import heapq
import io
import json
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, closing
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import av

from ..errors import OutputError
from ..util import replace_durably
from .containers import container_format, matroska_display_options, muxer_options, set_matroska_display_size
from .reader import open_container
from .segments import timestamps_path
from .source_meta import timeline_start

STATUS_TAG = "M2S_STATUS"  # global tag of an output converted from a source that lost frames: "partial"
_ATTACHED_PIC = av.stream.Disposition.attached_pic
# tags that describe the source file's own encoding, not its content: never copied
_STALE_TAGS = ("encoder", "major_brand", "minor_version", "compatible_brands", "duration", "bps", "number_of_frames",
               "number_of_bytes", "_statistics_", "handler_name", "vendor_id")


@dataclass
class _StreamMap:
    """Where each input stream's packets go, and the timeline shift (seconds) applied to all of them."""

    video: dict[int, tuple[int, object]] = field(default_factory=dict)  # segment stream -> (output, stream)
    copied: dict[int, object] = field(default_factory=dict)  # source stream -> output stream
    transcoded: dict[int, tuple[object, object]] = field(default_factory=dict)  # source -> (stream, resampler)
    offset: Fraction = Fraction(0)
    warnings: list[str] = field(default_factory=list)


@dataclass
class OutputTrack:
    """One ASS track for the join: its header (the script without events), packets and stream tags."""

    header: bytes
    packets: list[tuple[int, int, bytes]]  # (start ms, duration ms, Matroska ASS block payload)
    metadata: dict[str, str] = field(default_factory=dict)
    dispositions: tuple[str, ...] = ()

    def av_packets(self, stream) -> list[av.Packet]:
        out = []
        for start, duration, payload in self.packets:
            pkt = av.Packet(payload)
            pkt.pts = pkt.dts = start
            pkt.duration = duration
            pkt.time_base = Fraction(1, 1000)
            pkt.stream = stream
            out.append(pkt)
        return out


@dataclass
class JoinSubtitles:
    """What the join does with subtitles: source streams it leaves out and the tracks it adds."""

    drop: set[int] = field(default_factory=set)  # source stream indices not copied
    drop_all: bool = False  # --subtitles none
    tracks: list[OutputTrack] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def partial_path(final: Path) -> Path:
    return final.with_name(f".{final.stem}.partial{final.suffix}")


def join_segments(segments: Sequence[Path], source: str | None, outputs: Sequence[Path], *,
                  stereo_metadata: bool = True, rate: Fraction | None = None, sar: Fraction | None = None,
                  partial: bool = False, subtitles: JoinSubtitles | None = None) -> list[str]:
    """Remux the segments (and the source's audio/subtitle streams) into the final output file(s).

    Args:
        segments: completed segment files, in order.
        source: the input media file whose audio and subtitle streams are copied (None for images).
        outputs: one path, or two (the ``_L``/``_R`` files of a two-stream output outside Matroska).
        stereo_metadata: copy the segments' stereo tag onto Matroska outputs.
        rate: the nominal frame rate written into the video track (None: variable / unknown).
        sar: the pictures' sample aspect ratio (None: square).
        partial: tag the output as converted from a source that lost frames (:data:`STATUS_TAG`).
        subtitles: the source subtitle streams to leave out and the (3D) tracks to add in their place
            (:func:`mono2stereo_conv.subtitles.tracks.join_plan`); None: every stream copied.

    Returns:
        Warnings for the user (a stream that had to be transcoded or could not be carried).
    """
    if not segments:
        raise OutputError("no video was encoded (zero frames)")
    tmp_paths = [partial_path(p) for p in outputs]
    container = container_format(outputs[0])
    subtitles = subtitles or JoinSubtitles()
    stereo = _stereo_tag(segments[0]) if stereo_metadata else None
    options = {**muxer_options(container, partial), **matroska_display_options(container, sar, stereo)}
    try:
        with ExitStack() as stack:
            outs = [stack.enter_context(av.open(str(tmp), "w", format=container, options=options))
                    for tmp in tmp_paths]
            streams = _StreamMap(warnings=list(subtitles.warnings))
            geometry = _map_video(segments[0], outs, container, stereo, rate, sar, streams)
            src = stack.enter_context(open_container(source)) if source else None
            if src is not None:
                streams.offset = timeline_start(src)
                _map_source(src, outs[0], outputs[0], streams, subtitles)
                _copy_container_metadata(src, outs, streams.offset)
            added = _add_tracks(outs[0], subtitles)
            for out in outs:
                if partial:
                    out.metadata[STATUS_TAG] = "partial"
            packets = heapq.merge(stack.enter_context(closing(_video_packets(segments, streams.offset))),
                                  stack.enter_context(closing(_source_packets(src, streams))),
                                  ((None, pkt) for pkt in added), key=lambda item: _packet_time(item[1]))
            _mux_all(packets, outs, streams)
        if matroska_display_options(container, sar, stereo) and not set_matroska_display_size(
                tmp_paths[0], *geometry, sar, stereo):
            streams.warnings.append(f"{outputs[0]}: the pixel aspect ratio {sar} could not be written")
        for tmp, final in zip(tmp_paths, outputs, strict=True):
            replace_durably(tmp, final)
    except BaseException:
        for tmp in tmp_paths:
            tmp.unlink(missing_ok=True)
        raise
    return streams.warnings


def read_status(path: Path) -> str:
    """"partial" for an output written from a source that lost frames, else "ok" ("" when unreadable)."""
    try:
        with av.open(str(path), "r") as c:
            tags = {k.upper(): v for k, v in c.metadata.items()}
    except (OSError, av.error.FFmpegError):
        return ""
    return "partial" if tags.get(STATUS_TAG) == "partial" else "ok"


def _stereo_tag(segment: Path) -> str | None:
    with av.open(str(segment), "r") as c:
        return c.streams.video[0].metadata.get("stereo_mode")


def _map_video(first_segment: Path, outs: list, container: str, stereo: str | None, rate: Fraction | None,
               sar: Fraction | None, streams: _StreamMap) -> tuple[int, int]:
    """Video track(s) of the output(s); returns the picture size."""
    encoder_tb = _encoder_time_base(first_segment)
    with av.open(str(first_segment), "r") as first:
        for k, template in enumerate(first.streams.video):
            target = k if len(outs) == 2 else 0
            # opaque: keep the demuxer's codec; a new one is looked up by the *decoder's* name (libdav1d for
            # AV1), which has no encoder
            out_stream = outs[target].add_stream_from_template(template, opaque=True)
            if container in ("mp4", "mov") and encoder_tb is not None:
                out_stream.time_base = encoder_tb  # the track timescale: exact source timestamps
            if container in ("mp4", "mov") and template.codec_context.name == "hevc":
                out_stream.codec_context.codec_tag = "hvc1"  # parameter sets in the sample entry: Apple plays it
            if rate:
                out_stream.codec_context.framerate = rate
            if sar:  # Matroska segments with a stereo tag read back as square: the plan's value is the truth
                out_stream.codec_context.sample_aspect_ratio = sar
            if stereo and container in ("matroska", "webm"):
                out_stream.metadata["stereo_mode"] = stereo
            if "title" in template.metadata:
                out_stream.metadata["title"] = template.metadata["title"]
            out_stream.disposition = av.stream.Disposition.default
            streams.video[template.index] = (target, out_stream)
        return first.streams.video[0].codec_context.width, first.streams.video[0].codec_context.height


def _encoder_time_base(segment: Path) -> Fraction | None:
    try:
        return Fraction(json.loads(timestamps_path(segment).read_text())["time_base"])
    except (OSError, ValueError, KeyError):
        return None


def _map_source(src, main, main_path: Path, streams: _StreamMap, subtitles: JoinSubtitles) -> None:
    """Audio, subtitles (but those ``subtitles`` leaves out), cover art and attachments of the source go into the
    first (or only) output."""
    container = container_format(main_path)
    pictures = [s for s in src.streams.video if s.disposition & _ATTACHED_PIC]
    if container == "matroska":  # Matroska stores cover art as an attachment, not as a track
        _attach_pictures(src, main, pictures)
        pictures = []
    kept_subtitles = [] if subtitles.drop_all else [s for s in src.streams.subtitles if s.index not in subtitles.drop]
    for ins in list(src.streams.audio) + kept_subtitles + pictures:
        name = getattr(ins.codec_context, "name", None)  # None: no decoder in this build (packets still copy)
        # a damaged header without a sample rate cannot be copied: what decodes is transcoded
        damaged = ins.type == "audio" and name is not None and not ins.codec_context.sample_rate
        if not damaged and (name is None or name in main.supported_codecs or ins in pictures):
            try:
                streams.copied[ins.index] = out = main.add_stream_from_template(ins, opaque=True)
                _copy_stream_metadata(ins, out)
                continue
            except (ValueError, TypeError, AttributeError, av.error.FFmpegError):
                pass
        if name is None:
            streams.warnings.append(f"{ins.type} stream #{ins.index} (a codec this FFmpeg build does not know) "
                                    f"cannot be stored in {main_path.suffix}: dropped")
            continue
        if ins.type != "audio":
            streams.warnings.append(f"{ins.type} stream #{ins.index} ({name}) cannot be stored in "
                                    f"{main_path.suffix}: dropped (use .mkv to keep it)")
            continue
        codec = "libopus" if container == "webm" else "aac"
        rate = 48000 if codec == "libopus" else ins.codec_context.sample_rate or 48000  # Opus: 48 kHz
        out_audio = main.add_stream(codec, rate=rate)
        _copy_stream_metadata(ins, out_audio)
        resampler = av.AudioResampler(format=out_audio.format, layout=out_audio.layout, rate=out_audio.rate)
        streams.transcoded[ins.index] = (out_audio, resampler)
        streams.warnings.append(f"audio stream #{ins.index} ({name}) has no sample rate in its header (damaged?): "
                                f"transcoded to {codec} from what decodes" if damaged else
                                f"audio stream #{ins.index} ({name}) cannot be stored in {main_path.suffix}: "
                                f"transcoded to {codec} (use .mkv to copy it unchanged)")
    _copy_attachments(src, main, main_path, streams)


def _add_tracks(main, subtitles: JoinSubtitles) -> list[av.Packet]:
    """The added subtitle tracks' streams (tags, dispositions) and their packets, in time order."""
    packets = []
    for track in subtitles.tracks:
        with av.open(io.BytesIO(track.header), format="ass") as header:  # the header becomes the extradata
            out = main.add_stream_from_template(header.streams.subtitles[0], opaque=True)
        out.metadata.update(track.metadata)
        out.disposition = sum((getattr(av.stream.Disposition, d) for d in track.dispositions),
                              av.stream.Disposition(0))
        packets += track.av_packets(out)
    return sorted(packets, key=_packet_time)


def _attach_pictures(src, main, pictures: list) -> None:
    """Cover art (a source track with the attached-picture disposition, one packet) as a Matroska attachment."""
    if not pictures:
        return
    with open_container(src.name) as again:  # its own demuxer: the main one stays at the start
        for pic in pictures:
            packet = next((p for p in again.demux(again.streams[pic.index]) if p.size), None)
            if packet is not None:
                mime = pic.metadata.get("mimetype") or ("image/png" if pic.codec_context.name == "png" else "image/jpeg")
                name = pic.metadata.get("filename") or f"cover.{mime.split('/')[-1]}"
                main.add_attachment(name, mime, bytes(packet))


def _copy_attachments(src, main, main_path: Path, streams: _StreamMap) -> None:
    attachments = list(src.streams.attachments)
    if not attachments:
        return
    if container_format(main_path) != "matroska":
        names = ", ".join(a.metadata.get("filename", f"#{a.index}") for a in attachments)
        streams.warnings.append(f"attachments ({names}) cannot be stored in {main_path.suffix}: dropped "
                                "(use .mkv to keep them)")
        return
    for att in attachments:
        main.add_stream_from_template(att)  # the payload and its filename / mimetype tags


def _clean_tags(tags: dict[str, str]) -> dict[str, str]:
    return {k: v for k, v in tags.items() if not any(k.lower().startswith(s) for s in _STALE_TAGS)}


def _copy_stream_metadata(ins, out) -> None:
    out.metadata.update(_clean_tags(dict(ins.metadata)))
    out.disposition = ins.disposition


def _copy_container_metadata(src, outs: list, offset: Fraction) -> None:
    """Global tags and chapters (shifted with the timeline; chapters that end before 0 are dropped)."""
    tags = _clean_tags(dict(src.metadata))
    chapters = []
    for ch in src.chapters():
        shift = round(offset / ch["time_base"]) if ch["time_base"] else 0
        start, end = ch["start"] - shift, ch["end"] - shift
        if end > 0:
            chapters.append({**ch, "start": max(0, start), "end": end, "id": len(chapters) + 1})
    for out in outs:
        out.metadata.update(tags)
        if chapters:
            out.set_chapters(chapters)


def _packet_time(pkt: av.Packet) -> float:
    ts = pkt.dts if pkt.dts is not None else pkt.pts
    if ts is None or pkt.time_base is None:
        return float("-inf")
    return float(ts * pkt.time_base)


def _shift(pkt: av.Packet, offset: Fraction) -> None:
    if not offset or not pkt.time_base:
        return
    ticks = round(offset / pkt.time_base)
    if pkt.pts is not None:
        pkt.pts -= ticks
    if pkt.dts is not None:
        pkt.dts -= ticks


def _exact_timestamps(segment: Path) -> tuple[Fraction, dict[int, list]] | None:
    """The encoder's (pts, dts) of each stream's packets, in mux order (None: no timestamps file)."""
    try:
        data = json.loads(timestamps_path(segment).read_text())
    except (OSError, ValueError):
        return None
    per_stream: dict[int, list] = {}
    for k, *times in reversed(data["packets"]):  # reversed: pop() takes them in order
        per_stream.setdefault(k, []).append(times)
    return Fraction(data["time_base"]), per_stream


def _video_packets(segments: Sequence[Path], offset: Fraction) -> Iterator[tuple[int, av.Packet]]:
    for seg in segments:
        exact = _exact_timestamps(seg)
        with av.open(str(seg), "r") as c:
            for pkt in c.demux(c.streams.video):
                if not pkt.size:  # size 0: the demuxer's flush packet
                    continue
                if exact is not None and exact[1].get(pkt.stream.index):
                    _restore_times(pkt, exact[0], exact[1][pkt.stream.index].pop())
                _shift(pkt, offset)
                yield pkt.stream.index, pkt


def _restore_times(pkt: av.Packet, time_base: Fraction, times: list) -> None:
    """The encoder's exact pts, dts and duration in place of Matroska's milliseconds."""
    pts, dts, *rest = times
    duration = rest[0] if rest and rest[0] else None
    if duration is None and pkt.duration and pkt.time_base:
        duration = round(pkt.duration * pkt.time_base / time_base)
    pkt.pts, pkt.dts, pkt.time_base = pts, dts, time_base
    if duration:
        pkt.duration = duration


def _source_packets(src, streams: _StreamMap) -> Iterator[tuple[int, av.Packet]]:
    wanted = [s for s in src.streams if s.index in streams.copied or s.index in streams.transcoded] if src else []
    if not wanted:
        return
    for pkt in src.demux(wanted):
        if not pkt.size or _cut_by_edit_list(pkt):
            continue
        _shift(pkt, streams.offset)
        yield -1 - pkt.stream.index, pkt


def _cut_by_edit_list(pkt: av.Packet) -> bool:
    """A packet the source's edit list discards, ending more than one packet before the start (the one just
    before it is the decoder's pre-roll). Matroska has no edit lists: copied, they would play."""
    if not pkt.is_discard or pkt.pts is None or pkt.stream.start_time is None:
        return False
    duration = pkt.duration or 0
    return pkt.pts + 2 * duration <= pkt.stream.start_time


def _mux_all(packets: Iterator[tuple[int, av.Packet]], outs: list, streams: _StreamMap) -> None:
    last_dts: dict[int, int] = {}
    lost: dict[int, int] = {}  # source stream -> audio packets that did not decode
    for tag, pkt in packets:
        if tag is None:  # an added track's packet: its stream is set
            outs[0].mux(pkt)
        elif tag >= 0:
            target, out_stream = streams.video[tag]
            pkt.stream = out_stream
            _continue_dts(pkt, last_dts, tag)
            outs[target].mux(pkt)
        elif -1 - tag in streams.transcoded:
            out_audio, resampler = streams.transcoded[-1 - tag]
            try:
                frames = pkt.decode()
            except av.error.FFmpegError:  # as ffmpeg does: the packet's sound is lost, the rest goes on
                lost[-1 - tag] = lost.get(-1 - tag, 0) + 1
                continue
            for frame in frames:
                _encode_audio(outs[0], out_audio, resampler.resample(frame))
        else:
            pkt.stream = streams.copied[-1 - tag]
            outs[0].mux(pkt)
    for out_audio, resampler in streams.transcoded.values():
        _encode_audio(outs[0], out_audio, resampler.resample(None))
        for opkt in out_audio.encode(None):
            outs[0].mux(opkt)
    streams.warnings += [f"audio stream #{index}: {n} packet(s) could not be decoded; their sound is missing"
                         for index, n in sorted(lost.items())]


def _encode_audio(out, out_audio, frames) -> None:
    for frame in frames:
        for opkt in out_audio.encode(frame):
            out.mux(opkt)


def _continue_dts(pkt: av.Packet, last_dts: dict[int, int], key: int) -> None:
    """Segments are independent encodes. With B-frames the first packets of a segment have DTS before the
    previous segment's last one (or negative DTS, which Matroska cannot store: they demux as None): they get
    the next free DTS, so the joined stream's DTS stays strictly increasing. PTS (the timing) is never changed."""
    prev = last_dts.get(key)
    if prev is not None and (pkt.dts is None or pkt.dts <= prev):
        pkt.dts = prev + 1
        if pkt.pts is not None and pkt.pts < pkt.dts:
            raise OutputError("the encoder's frame reordering does not fit between two segments; convert again "
                              "with a larger --segment-frames")
    if pkt.dts is not None:
        last_dts[key] = pkt.dts
