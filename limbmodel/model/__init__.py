"""The limb: the subject's parameters, its URDF, and the Pinocchio model with both loop closures."""

from limbmodel.model.limb import LimbModel, LoopClosure, load
from limbmodel.model.params import PAPER, LimbParameters
from limbmodel.model.urdf import build_urdf

__all__ = ["PAPER", "LimbModel", "LimbParameters", "LoopClosure", "build_urdf", "load"]
