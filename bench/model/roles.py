"""Roles: the names the bench, its rig files and the simulated bench give the two axes of the
gimbal and the devices of a rig. One definition, here beside the optics because the axes are
the model's (docs/architecture.md §3: ``ns`` turns β about the fixed outer axis, ``ew`` turns
α about the mirror-fixed inner axis) and because ``fakes`` may import ``bench.model`` and
nothing else of the bench."""

AXIS_ROLES = ("ns", "ew")  # [axes.ns] / [axes.ew] and [encoders.ns] / [encoders.ew] of a rig
# every device of a rig by role: each axis's drive and encoder, then the truth sensor (the
# keys of a rig's fault table and of the simulated bench's devices)
DEVICE_ROLES = (*(f"axis.{r}" for r in AXIS_ROLES), *(f"encoder.{r}" for r in AXIS_ROLES), "truth")
