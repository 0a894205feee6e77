"""RGB frames of a search, drawn in numpy: what the adapters' ``render()`` returns and what
``mbmarl replay`` animates.

A plume world is seen from above at the first live agent's depth (the field's layer nearest
to it), its readings in log colour (dark: nothing read there); the grid as its cells (walls,
the goal). Each agent is a coloured square with its trail; the source is ringed once some
agent has found it (a viewer, not a controller: it reads the environment's target, which no
controller does). A frame costs a copy of the background and the agents' squares: trails are
drawn into a layer of their own as the agents move, so a 1000-step episode records in
seconds.
"""

from __future__ import annotations

import numpy as np

# viridis at 6 stops: a perceptually even map without importing matplotlib for every frame
_MAP = np.array([[68, 1, 84], [65, 68, 135], [42, 120, 142], [34, 168, 132], [122, 209, 81],
                 [253, 231, 37]], np.float64)
AGENT_COLOURS = np.array([[228, 26, 28], [55, 126, 184], [255, 127, 0], [152, 78, 163],
                          [247, 129, 191], [166, 86, 40], [255, 255, 51], [77, 175, 74]],
                         np.uint8)
EMPTY = np.array([20, 20, 28], np.uint8)  # where nothing is read
WALL, FREE, GOAL, RING, LINK = (np.array(c, np.uint8) for c in
                                ([110, 110, 110], [34, 34, 44], [60, 200, 90], [255, 255, 255],
                                 [240, 240, 240]))
MAX_PIXELS = 4096  # the longer side of a frame


def _lut(levels: int = 256) -> np.ndarray:
    t = np.linspace(0.0, 1.0, levels) * (len(_MAP) - 1)
    i = np.minimum(t.astype(int), len(_MAP) - 2)
    f = (t - i)[:, None]
    return ((1 - f) * _MAP[i] + f * _MAP[i + 1]).round().astype(np.uint8)


_LUT = _lut()


def colour(values: np.ndarray) -> np.ndarray:
    """``[...] in [0, 1] -> [..., 3]`` uint8 along the map (256 levels)."""
    return _LUT[(np.clip(values, 0.0, 1.0) * 255).astype(np.uint8)]


def check_size(size) -> int:
    from mbmarl.support.errors import InputError

    if isinstance(size, bool) or not isinstance(size, int | np.integer) or not (
            16 <= size <= MAX_PIXELS):
        raise InputError(f"a frame's size must be an integer in 16..{MAX_PIXELS}, got {size!r}")
    return int(size)


class Frames:
    """Frames of one environment's episodes. ``start(positions, field_index)`` at a reset,
    ``draw(positions, found)`` after each step (positions ``[n, dims]`` as the observations
    give them: from the box's lower corner, or grid cells)."""

    def __init__(self, env, size: int = 320):
        self.env, self.size = env, check_size(size)
        self.grid = hasattr(env, "layout")
        if self.grid:
            self.extent = np.array(env.layout().shape, float)  # cell i spans [i, i + 1)
            self.offset = 0.5
        else:
            self.extent = np.maximum(np.asarray(self._field(0).extent[:2], float), 1e-12)
            self.offset = 0.0
        self._targets = None
        longer = float(self.extent.max())
        self.shape = tuple(max(8, int(round(size * e / longer))) for e in self.extent)  # [x, y]
        self._layers: dict = {}
        self._depths: dict = {}
        self.field_index = 0
        self.trail = None
        self.last = None

    def sibling(self) -> Frames:
        """Frames of another copy of the same environment, sharing the drawn backgrounds."""
        other = Frames.__new__(Frames)
        other.__dict__.update(self.__dict__)
        other.trail = other.last = None
        return other

    def _field(self, i: int):
        return self.env.fields[i] if hasattr(self.env, "fields") else self.env.field

    # ---- the background -----------------------------------------------------------------

    def _grid_background(self) -> np.ndarray:
        if "grid" in self._layers:
            return self._layers["grid"]
        lay = self.env.layout()  # [x, y] characters
        img = np.where((lay == "W")[..., None], WALL, np.where((lay == "G")[..., None], GOAL,
                                                                FREE))
        ix = np.minimum((np.arange(self.shape[0]) * lay.shape[0]) // self.shape[0],
                        lay.shape[0] - 1)
        iy = np.minimum((np.arange(self.shape[1]) * lay.shape[1]) // self.shape[1],
                        lay.shape[1] - 1)
        self._layers["grid"] = np.ascontiguousarray(img[ix][:, iy].transpose(1, 0, 2))
        return self._layers["grid"]

    def _plume_background(self, z: float) -> np.ndarray:
        fld = self._field(self.field_index)
        if self.field_index not in self._depths:
            self._depths[self.field_index] = np.unique(fld.points[:, 2] - fld.lower[2])
        zs = self._depths[self.field_index]
        layer = float(zs[np.abs(zs - z).argmin()])
        key = (self.field_index, layer)
        if key not in self._layers:
            gx = (np.arange(self.shape[0]) + 0.5) / self.shape[0] * self.extent[0]
            gy = (self.shape[1] - np.arange(self.shape[1]) - 0.5) / self.shape[1] * self.extent[1]
            yy, xx = np.meshgrid(gy, gx, indexing="ij")
            rel = np.stack([xx.ravel(), yy.ravel(), np.full(xx.size, layer)], 1)
            c = fld.conc[self._nearest(rel)].reshape(self.shape[::-1])
            positive = fld.conc[fld.conc > 0]
            lo, hi = np.log(positive.min()), np.log(positive.max())
            t = (np.log(np.maximum(c, positive.min())) - lo) / max(hi - lo, 1e-12)
            self._layers[key] = np.where((c > 0)[..., None], colour(t), EMPTY)
        return self._layers[key]

    def _nearest(self, rel):
        """Nearest field point of each position: the environment's own lookup (what an
        agent there would read), else the field's tree."""
        env = self.env.envs[self.field_index] if hasattr(self.env, "envs") else self.env
        if hasattr(env, "lookup"):
            return env.lookup.query(rel)
        fld = self._field(self.field_index)
        return fld.tree.query(rel + fld.lower)[1]

    # ---- drawing ---------------------------------------------------------------------------

    def _pixels(self, positions) -> np.ndarray:
        """``[n, 2]`` pixel indices (x, y) of positions."""
        p = np.asarray(positions, float)[:, :2] + self.offset
        px = np.clip(np.floor(p / self.extent * np.array(self.shape)).astype(int), 0,
                     np.array(self.shape) - 1)
        if not self.grid:  # a map's y grows upwards (the grid's, as minigrid's, downwards)
            px[:, 1] = self.shape[1] - 1 - px[:, 1]
        return px

    def start(self, positions, field_index: int = 0) -> None:
        self.field_index = int(field_index)
        self.trail = np.zeros((*self.shape[::-1], 3), np.uint8)  # [y, x]
        self.drawn = np.zeros(self.shape[::-1] + (1,), bool)
        self.pos = np.asarray(positions, float)
        self.last = self._pixels(self.pos)

    def _segment(self, a, b, rgb) -> None:
        steps = int(np.abs(b - a).max()) + 1
        t = np.linspace(0.0, 1.0, steps)[:, None]
        pts = np.round(a + t * (b - a)).astype(int)
        self.trail[pts[:, 1], pts[:, 0]] = rgb // 2 + 60
        self.drawn[pts[:, 1], pts[:, 0]] = True

    def move(self, positions) -> None:
        """The agents are now at ``positions``: their trails grow to there."""
        if self.trail is None:
            self.start(positions)
        self.pos = np.asarray(positions, float)
        px = self._pixels(self.pos)
        for i in range(len(px)):
            self._segment(self.last[i], px[i], AGENT_COLOURS[i % len(AGENT_COLOURS)])
        self.last = px

    def image(self, found=None, live=None, link=None) -> np.ndarray:
        """``[height, width, 3]`` uint8 of the agents where :meth:`move` last put them: columns
        are x, rows y (upwards on a plume's map, downwards on the grid, as minigrid's).
        ``link [receiver, sender]``: the messages of the last step that arrived, a line between
        two agents (white both ways, grey one way, none where both were lost)."""
        pos, px = self.pos, self.last
        live = np.ones(len(pos), bool) if live is None else np.asarray(live, bool)
        if self.grid:
            bg = self._grid_background()
        else:
            z = pos[np.argmax(live), 2] if pos.shape[1] > 2 else 0.0
            bg = self._plume_background(float(z))
        img = np.where(self.drawn, self.trail, bg)
        if link is not None:
            self._links(img, np.asarray(link, bool))
        r = max(1, self.size // 80)
        if found is not None and np.any(found) and not self.grid:
            self._ring(img, self._source(), 3 * r)
        for i, (x, y) in enumerate(px):
            img[max(0, y - r): y + r + 1, max(0, x - r): x + r + 1] = AGENT_COLOURS[
                i % len(AGENT_COLOURS)]
        return img

    def draw(self, positions, found=None, live=None) -> np.ndarray:
        """:meth:`move` then :meth:`image`."""
        self.move(positions)
        return self.image(found, live)

    def _links(self, img, link) -> None:
        px = self.last
        for i in range(len(px)):
            for j in range(i + 1, len(px)):
                both, one = link[i, j] & link[j, i], link[i, j] | link[j, i]
                if one:
                    a, b = px[i].astype(float), px[j].astype(float)
                    t = np.linspace(0.0, 1.0, int(np.abs(b - a).max()) + 1)[:, None]
                    pts = np.round(a + t * (b - a)).astype(int)
                    img[pts[:, 1], pts[:, 0]] = LINK if both else LINK // 2

    def _source(self):
        if self._targets is None:
            self._targets = np.asarray(self.env.default_params().target)
        t = self._targets
        return t[self.field_index] if t.ndim > 1 else t

    def _ring(self, img, centre, radius: int) -> None:
        cx, cy = self._pixels(np.asarray(centre)[None])[0]
        ang = np.linspace(0, 2 * np.pi, 8 * radius + 8)
        xs = np.clip(np.round(cx + radius * np.cos(ang)).astype(int), 0, self.shape[0] - 1)
        ys = np.clip(np.round(cy + radius * np.sin(ang)).astype(int), 0, self.shape[1] - 1)
        img[ys, xs] = RING
