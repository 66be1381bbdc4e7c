"""The one place that knows G-code.

- `gcodegen.gcode.flavors`: the firmware flavours, one table row each (names in PrusaSlicer and
  Cura, how limits, temperatures, M204, object labels, progress, retraction and pressure advance
  are written and read).
- `gcodegen.gcode.reader`: the tokenizer and one handler per command (GcodeReader), feeding hooks;
  the estimator and the twin read through it.
- `gcodegen.gcode.limits`: MachineLimits (defaults: the profile schema's), limits_from_profile.
- `gcodegen.gcode.planner`: the kinematic planner (junctions, trapezoids, PrusaSlicer's planner).

gcodegen.estimate composes reader and planner; gcodegen.writer writes G-code from the flavour
table. Nothing is imported here, so `gcodegen.profile` can import `flavors` without a cycle.
"""
