"""MuJoCo-side tooling (needs the ``sim`` extra: ``pip install geoprop-fk[sim]``)."""
