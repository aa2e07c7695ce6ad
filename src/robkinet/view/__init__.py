"""``robkinet view``: a browser page where a dragged target pose is answered live (viser).

:class:`SamplerView` holds the scene (the robot, its alternatives as translucent ghosts, a
transform gizmo, the GUI) and answers each target in :meth:`SamplerView.update`, so it can be
driven without a browser; :func:`serve` runs one until Ctrl-C; :func:`with_scene` puts a URDF
robot's sampler among other obstacles. Needs the view extra (``pip install 'robkinet[view]'``:
viser, yourdfpy; URDF robots also the urdf extra).
"""

from __future__ import annotations

from ..errors import RobkinetError

try:
    import viser  # noqa: F401 - fail here with one line, not deep inside the scene code
except ImportError:
    raise RobkinetError("robkinet view needs the view extra: pip install 'robkinet[view]'") from None

from .app import Answer, SamplerView, serve, urdf_sampler, with_scene

__all__ = ["Answer", "SamplerView", "serve", "urdf_sampler", "with_scene"]
