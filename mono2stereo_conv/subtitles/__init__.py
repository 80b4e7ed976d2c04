"""Subtitles that read in 3D: every text track of the input placed in each eye of a packed picture, at a depth
in front of what it covers.

    sources    the text tracks of an input (streams and sidecars) as pysubs2 documents
    placement  each event's box in the eye, the per-frame disparity statistics under it, one depth per event
    stereo     one ASS event per eye (layout packing, squeeze, disparity shift, seam clip) and the tracks the
               join muxes

The README ("Subtitles in 3D") describes the data flow and the options.
"""
