"""sweepmap: a handheld mine detector as a mapping instrument.

Data flows one way: session -> calibration -> markers -> navigation -> imaging -> targets ->
report; :mod:`sweepmap.pipeline` is the only module that imports every stage.
"""

__version__ = "0.1.0"
