"""MeshCat views of a solved motion (the ``[viz]`` extra; MeshCat is imported only when a view is built)."""

from limbmodel.viz.meshcat_view import view_trial

__all__ = ["view_trial"]
