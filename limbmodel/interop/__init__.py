"""Export the limb to other tools: OpenSim 4.x (:func:`export_opensim`, :func:`build_osim`, :func:`motion_table`)."""

from limbmodel.interop.opensim import MODEL_FILE, MOTION_FILE, OpenSimExport, build_osim, export_opensim, motion_table

__all__ = ["MODEL_FILE", "MOTION_FILE", "OpenSimExport", "build_osim", "export_opensim", "motion_table"]
