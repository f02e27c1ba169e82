"""``python -m limbmodel.model``: regenerate the shipped URDF copies from the paper's parameters."""

from limbmodel.model.urdf import main

main()
