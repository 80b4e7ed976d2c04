"""The per-frame path of a conversion, one stage per module, each a generator over typed records.

    decode (io.reader: Frame)
      -> depth       (stages.depth:      DepthRecord      - the depth source's DisparityFrame)
      -> shots       (stages.shots:      ShotRecord       - shot index, cut flag)
      -> statistics  (stages.statistics: StatsRecord      - look-ahead, EMA-smoothed ScaleStats)
      -> mapping     (stages.mapping:    DisparityRecord  - pixel disparity of the output frame)
      -> window      (stages.window:     DisparityRecord  - floating-window widths in the state)
      -> synthesis   (stages.synthesis:  StereoFrame      - left and right views; then the window's bands)
      -> pack        (layouts:           the encoder's pictures)
      -> encode      (io.segments)

:class:`~mono2stereo_conv.converter.StereoConverter` chains them (top-down, in one method). Each record carries
the resume state of every stage *as of that frame* (a plain, JSON-able value), so a segment cut after any
frame can be resumed exactly; no stage is read after the fact.
"""

from .depth import DepthStage
from .mapping import DisparityMapping
from .records import DepthRecord, DisparityRecord, ShotRecord, StatsRecord, StereoFrame
from .shots import ShotDetector
from .statistics import DepthStatistics
from .synthesis import ViewSynthesis

__all__ = [
    "DepthRecord",
    "DepthStage",
    "DepthStatistics",
    "DisparityMapping",
    "DisparityRecord",
    "ShotDetector",
    "ShotRecord",
    "StatsRecord",
    "StereoFrame",
    "ViewSynthesis",
]
