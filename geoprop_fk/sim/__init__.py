"""MuJoCo-side tooling (needs the ``sim`` extra: ``pip install geoprop-fk[sim]``).

The headless GL backend (``MUJOCO_GL``) is chosen when :mod:`geoprop_fk` is imported; see
:mod:`geoprop_fk._gl` and :mod:`geoprop_fk.sim.render`.
"""
