"""Physics of the rig (the digital twin).

``params`` (calibration schemas), ``muscle`` (force map, volume, hysteresis element),
``valve`` (MPYE command, spool, orifice flow), ``mechanism`` (slider-crank, gravity),
``plant`` (the coupled ODE: :class:`~pam_rt.twin.plant.Twin`), ``analysis`` (static map,
local models, pressure-loop bandwidth). Numbers and sources: ../shared/reference/twin.md
and calibration/*.yaml.
"""
