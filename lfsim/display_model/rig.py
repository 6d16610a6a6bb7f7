"""A 3-D picture of the display rig (issue 10 §7): screen, side mirrors, physical and mirrored
projectors, a few frusta, the model's box, the viewing zone, the virtual observer ``V`` and eyes.

Two steps, kept apart as in pyvista itself: :func:`rig_mesh` builds the geometry as a
``pyvista.MultiBlock`` of named ``PolyData`` parts (testable without rendering), and
:func:`rig_picture` draws it off-screen into a PNG. Coordinates are display metres (SPEC §1:
screen centred at the origin, ``y`` up, ``z`` towards the viewers, projectors at ``z < 0``).

Parts (block names; a part with nothing to draw is left out):

* ``screen``: the ``W × H`` rectangle at ``z = 0``;
* ``mirrors``: the side mirrors (:attr:`.Display.mirror_planes`, rectangles ``x = ±W/2``);
* ``projectors``: the physical projectors (:attr:`.projectors.Projector.physical_position`);
* ``mirrored_projectors``: centres of projection seen from the screen through a mirror
  (:meth:`.Display.virtual_centres` with reflections, or a folded ``Projector.position``);
* ``frusta``: for ``frusta`` centres spread over the row, the pyramid from the centre ``E'`` to
  the part of the screen it lights (line cells);
* ``model``: the placed volume's box (8 corners of the index box through
  :meth:`.Placement.index_to_display`);
* ``viewing_zone``: the eyes that see the whole screen lit at the observer's height,
  ``|x| + W/2 ≤ z tan(FOV/2)`` (:meth:`.Display.viewing_zone`), from its apex depth to 1.5 ``V_z``;
* ``observer``: ``V``; ``eyes``: the given eye positions.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..errors import LfsimError
from .display import Display

if TYPE_CHECKING:                     # pyvista loads only when a rig is built
    import pyvista as pv

#: colour of each part in :func:`rig_picture`
COLOURS = {"screen": "lightgrey", "mirrors": "lightsteelblue", "projectors": "black",
           "mirrored_projectors": "darkorange", "frusta": "seagreen", "model": "crimson",
           "viewing_zone": "gold", "observer": "royalblue", "eyes": "magenta"}


def rig_mesh(display: Display, *, placement=None, model_shape=(1, 1, 1),
             model_spacing=(1.0, 1.0, 1.0), eyes=(), frusta: int = 4):
    """The rig as a ``pyvista.MultiBlock`` of named ``PolyData`` parts (see the module docstring).

    Parameters
    ----------
    display : the :class:`.Display`.
    placement : :class:`.Placement` of the model, or None (no model box).
    model_shape, model_spacing : the volume's ``(n_z, n_y, n_x)`` and voxel spacing ``(x, y, z)``
        (default a cube), for the box.
    eyes : eye positions ``(x, y, z)``, metres.
    frusta : how many centres of projection get their frustum drawn (0: none).
    """
    import pyvista as pv

    if not isinstance(display, Display):
        raise LfsimError(f"display must be a Display (got {type(display).__name__})")
    eyes = np.asarray(eyes, np.float64).reshape(-1, 3) if len(eyes) else np.zeros((0, 3))
    if not np.isfinite(eyes).all():
        raise LfsimError("eye positions must be finite (x, y, z) metres")
    if int(frusta) != frusta or frusta < 0:
        raise LfsimError(f"frusta {frusta!r} must be an integer >= 0")
    w, h = display.screen_size
    parts = {"screen": _quads(pv, [_rectangle((0, 0, 0), (w, 0, 0), (0, h, 0))])}
    mirrors = [np.asarray(m.corners(), np.float64) for m in _mirror_planes(display)]
    if mirrors:
        parts["mirrors"] = _quads(pv, mirrors)
    parts["projectors"] = pv.PolyData(np.array([p.physical_position for p in display.projectors],
                                               np.float64))
    centres, ranges = _centres(display)
    mirrored = centres[ranges[:, 2] > 0]
    if len(mirrored):
        parts["mirrored_projectors"] = pv.PolyData(mirrored)
    if frusta:
        pick = np.unique(np.linspace(0, len(centres) - 1, int(frusta)).round().astype(int))
        parts["frusta"] = _frusta(pv, centres[pick], ranges[pick, :2], h)
    if placement is not None:
        parts["model"] = _box(pv, placement.index_to_display(tuple(model_shape),
                                                              tuple(model_spacing)),
                              model_shape)
    zone = _viewing_zone(pv, display)
    if zone is not None:
        parts["viewing_zone"] = zone
    parts["observer"] = pv.PolyData(display.observer[None, :].astype(np.float64))
    if len(eyes):
        parts["eyes"] = pv.PolyData(eyes)
    return pv.MultiBlock(parts)


def rig_picture(display: Display, path, *, placement=None, model_shape=(1, 1, 1),
                model_spacing=(1.0, 1.0, 1.0), eyes=(), frusta: int = 4,
                size=(1600, 1000)) -> Path:
    """Draw :func:`rig_mesh` off-screen into the PNG ``path`` (``size`` = ``(width, height)``
    pixels), seen from above, right and in front; the file appears whole or not at all.

    Renders through VTK's EGL window (Mesa ``libEGL``, ``libgl1-mesa-dri``; no X server)."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise LfsimError(f"rig picture {path}: the file must end in .png")
    if not path.resolve().parent.is_dir():
        raise LfsimError(f"rig picture {path}: folder {path.parent} does not exist; create it first")
    if len(size) != 2 or any(int(v) != v or v < 16 for v in size):
        raise LfsimError(f"rig picture size {tuple(size)} must be two integers >= 16 (width, height)")
    mesh = rig_mesh(display, placement=placement, model_shape=model_shape,
                    model_spacing=model_spacing, eyes=eyes, frusta=frusta)
    # VTK picks an X window first and warns where there is none; EGL renders without one
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista as pv

    plotter = pv.Plotter(off_screen=True, window_size=(int(size[0]), int(size[1])))
    try:
        plotter.set_background("white")
        for name in mesh.keys():
            _draw(plotter, name, mesh[name])
        plotter.add_legend([(n.replace("_", " "), COLOURS[n]) for n in mesh.keys()],
                           bcolor="white", size=(0.22, 0.3), loc="upper left")
        plotter.add_axes(color="black")
        # from above, right and in front: screen, cabinet and zone all in view
        plotter.view_vector((1.0, 0.9, 0.8), viewup=(0.0, 1.0, 0.0))
        plotter.reset_camera()
        plotter.camera.zoom(1.15)
        tmp = path.with_name(f".{path.name}.tmp.png")
        try:
            plotter.screenshot(str(tmp))
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
    finally:
        plotter.close()
    return path


# -- parts ---------------------------------------------------------------------------------------
def _draw(plotter, name: str, part) -> None:
    colour = COLOURS[name]
    if name in ("projectors", "mirrored_projectors", "observer", "eyes"):
        plotter.add_mesh(part, color=colour, point_size=14 if name in ("observer", "eyes") else 9,
                         render_points_as_spheres=True)
    elif name in ("frusta", "model"):
        plotter.add_mesh(part, color=colour, line_width=2)
    else:
        plotter.add_mesh(part, color=colour, opacity=0.45 if name != "screen" else 0.8,
                         show_edges=True, edge_color="dimgray")


def _rectangle(centre, across, up) -> np.ndarray:
    """(4, 3) corners of the rectangle ``centre ± across/2 ± up/2``, in order around it."""
    c, a, u = (np.asarray(v, np.float64) / k for v, k in ((centre, 1), (across, 2), (up, 2)))
    return np.array([c - a - u, c + a - u, c + a + u, c - a + u])


def _quads(pv, quads) -> pv.PolyData:
    points = np.concatenate(quads)
    faces = np.concatenate([[4, *range(4 * k, 4 * k + 4)] for k in range(len(quads))])
    return pv.PolyData(points, faces=faces)


def _lines(pv, points, segments) -> pv.PolyData:
    lines = np.concatenate([[2, a, b] for a, b in segments])
    return pv.PolyData(np.asarray(points, np.float64), lines=lines)


def _mirror_planes(display: Display):
    """The side mirrors from the display's API; without it, the planes ``x = ±W/2`` between the
    deepest projector and the screen."""
    planes = getattr(display, "mirror_planes", None)
    if planes is not None:
        return tuple(planes() if callable(planes) else planes)
    if not display.mirrors:
        return ()
    from .projectors import MirrorPlane
    w, h = display.screen_size
    depth = max(-p.physical_position[2] for p in display.projectors)
    return tuple(MirrorPlane(x=s * w / 2, normal=(-s, 0.0, 0.0), y_range=(-h / 2, h / 2),
                             z_range=(-depth, 0.0)) for s in (-1.0, 1.0))


def _centres(display: Display) -> tuple[np.ndarray, np.ndarray]:
    """Centres of projection seen from the screen, (n, 3) m, and per centre ``(x0, x1,
    reflections)``: the screen interval it lights and how often its light was mirrored."""
    w = display.screen_width
    # a whole-screen projector folded by a mirror: all its light comes from its mirror image
    folded = [tuple(p.position) != tuple(p.physical_position) for p in display.projectors]
    if hasattr(display, "virtual_centres"):
        cs = display.virtual_centres()
        return (np.array([c.position for c in cs], np.float64),
                np.array([(*c.screen_range, max(c.reflections, folded[c.projector]))
                          for c in cs], np.float64))
    e = np.array([p.position for p in display.projectors], np.float64)
    return e, np.array([(-w / 2, w / 2, float(f)) for f in folded], np.float64)


def _frusta(pv, centres: np.ndarray, ranges: np.ndarray, height: float) -> pv.PolyData:
    """Line pyramids from each centre to the corners of its lit screen interval."""
    points, segments = [], []
    for e, (x0, x1) in zip(centres, ranges):
        base = len(points)
        points += [e, (x0, -height / 2, 0), (x1, -height / 2, 0), (x1, height / 2, 0),
                   (x0, height / 2, 0)]
        segments += [(base, base + k) for k in range(1, 5)]
        segments += [(base + k, base + k % 4 + 1) for k in range(1, 5)]
    return _lines(pv, np.array(points, np.float64), segments)


def _box(pv, index_to_display: np.ndarray, shape_zyx) -> pv.PolyData:
    """The 12 edges of the volume's index box ``[0, n]³`` placed in the display."""
    n = np.array(shape_zyx[::-1], np.float64)                      # (x, y, z)
    corners = np.array([[(c >> a) & 1 for a in range(3)] for c in range(8)], np.float64) * n
    points = corners @ index_to_display[:3, :3].T + index_to_display[:3, 3]
    edges = [(a, a | 1 << k) for a in range(8) for k in range(3) if not a >> k & 1]
    return _lines(pv, points, edges)


def _viewing_zone(pv, display: Display):
    """The zone at the observer's height as a flat quad from the apex (zero width, at
    ``z0 = W / (2 tan(FOV/2))``) to ``max(1.5 V_z, 1.2 z0)``; None if it has no width there."""
    z0 = display.screen_width / (2.0 * np.tan(display.fov / 2.0))
    z1 = max(1.5 * display.observer_distance, 1.2 * z0)
    x0, x1 = display.viewing_zone(z1)
    if not x1 > x0:
        return None
    y = display.observer_height
    quad = np.array([[0.0, y, z0], [0.0, y, z0], [x1, y, z1], [x0, y, z1]])
    quad[0, 0], quad[1, 0] = -1e-4, 1e-4                           # a sliver at the apex
    return _quads(pv, [quad])
