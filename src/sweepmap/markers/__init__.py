"""The markers stage: detect, identify and localise complex magnetic markers in the detector
signal (thesis sections 5.1.3-5.1.4; docs/markers.md)."""

from sweepmap.markers.design import MarkerDesign, design_markers
from sweepmap.markers.detect import Detection, MarkerConfig, MarkerDetection, detect_markers
from sweepmap.markers.geometry import crossings
from sweepmap.markers.output import plot_detection, write_marker_fixes
from sweepmap.markers.templates import LearnedTemplates, PhysicsTemplates, TemplateBank

__all__ = [
    "Detection",
    "LearnedTemplates",
    "MarkerConfig",
    "MarkerDesign",
    "MarkerDetection",
    "PhysicsTemplates",
    "TemplateBank",
    "crossings",
    "design_markers",
    "detect_markers",
    "plot_detection",
    "write_marker_fixes",
]
