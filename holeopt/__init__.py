"""holeopt: circular holes of a mesh, their weights, the build orientation and the layer table."""

#: the stl2gcode version (pyproject.toml reads it from here)
__version__ = "0.1.0"
