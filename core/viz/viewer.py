"""An interactive episode viewer: one self-contained HTML file (plotly, works offline).

The page shows an output episode's point cloud frame by frame (time slider and play button),
coloured by point label or by rgb, with the source episode it came from beside it on the same
slider, the end-effector path of both, the source and new docks drawn as base footprints, and
the segment kind (motion / skill) of every frame. When the dataset's ``camera`` attribute is
there, the 3-D view starts from that camera's viewpoint.

Size: coordinates go into the page as int16 millimetres and colours as one uint8 index per
point into a palette shared by every frame (labels, or rgb quantised to 3-3-2 bits), both
base64-packed typed arrays; a 100-frame 1024-point episode with its source is ~7 MB, most of it
plotly.js itself.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import frames
from ..atomic import write_text_atomic
from . import COLOUR_MODES

#: label 0 scene, 1 robot, k >= 2 the object with that label (the dataset contract)
LABEL_NAMES = {0: "scene", 1: "robot"}
LABEL_PALETTE = (
    "#9a9a9a",
    "#e8743b",
    "#1f77b4",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#17becf",
    "#bcbd22",
)
#: drawn footprint of the arm's base at a dock: a square this wide (m), with a heading arrow
FOOTPRINT_SIDE_M = 0.2
HEADING_M = 0.15
PLAY_FRAME_MS = 100
PLOTLY_HALF_FOV = np.pi / 8  # plotly.js's 3-D perspective: 45 degrees vertical
SYNTH_COLOUR = "#c2185b"  # the synthesized side's path and dock: a colour no label uses


@dataclass(frozen=True)
class ViewerConfig:
    """colour: ``label`` (scene, robot, each object), ``rgb`` (the cloud's colour channels) or ``auto``
    (label when the dataset has ``data/point_label``, else rgb, else height)."""

    colour: str = "auto"

    def __post_init__(self) -> None:
        if self.colour not in COLOUR_MODES:
            raise ValueError(f"colour: expected one of {', '.join(COLOUR_MODES)}, got {self.colour!r}")


@dataclass
class Side:
    """One panel's episode, ready to draw.

    xyz_mm: ``(T, N, 3) int16`` world mm. colour: ``(T, N) uint8`` indices into ``mode``'s palette.
    ee_mm: ``(T, 3) float32`` end-effector positions, world mm. dock: ``(3,)`` x, y m, yaw rad.
    frame_of: ``(F,) int`` which of this side's frames each slider step shows.
    """

    title: str
    xyz_mm: np.ndarray
    colour: np.ndarray
    ee_mm: np.ndarray
    gripper_closed: np.ndarray
    dock: np.ndarray
    frame_of: np.ndarray
    mode: str = "label"


@dataclass(frozen=True)
class ViewerResult:
    path: Path
    bytes: int
    seconds: float
    frames: int


def quantise_mm(xyz: np.ndarray) -> np.ndarray:
    """``(..., 3) float`` world metres -> ``(..., 3) int16`` millimetres (±32 m)."""
    mm = np.rint(np.asarray(xyz, dtype=np.float64) * 1000.0)
    if mm.size and np.abs(mm).max() > np.iinfo(np.int16).max:
        raise ValueError("point cloud: coordinates beyond ±32 m cannot be drawn at mm resolution")
    return mm.astype(np.int16)


def rgb_palette() -> list[str]:
    """The 256 colours of the 3-3-2 bit rgb code :func:`rgb_indices` produces."""
    idx = np.arange(256)
    r, g, b = (idx >> 5) & 7, (idx >> 2) & 7, idx & 3
    channels = zip(r * 255 // 7, g * 255 // 7, b * 255 // 3, strict=True)
    return [f"rgb({int(x)},{int(y)},{int(z)})" for x, y, z in channels]


def rgb_indices(rgb: np.ndarray) -> np.ndarray:
    """``(..., 3)`` rgb 0-255 -> ``(...,) uint8`` 3-3-2 bit palette indices (see :func:`rgb_palette`)."""
    c = np.clip(np.rint(np.asarray(rgb, dtype=np.float32)), 0, 255).astype(np.uint16)
    return (
        ((c[..., 0] * 7 + 127) // 255) << 5 | ((c[..., 1] * 7 + 127) // 255) << 2 | ((c[..., 2] * 3 + 127) // 255)
    ).astype(np.uint8)


def height_indices(z: np.ndarray, low: float, high: float) -> np.ndarray:
    """``(...,)`` heights (any unit) -> ``(...,) uint8`` 0-255 over [low, high] (for a colour ramp)."""
    span = max(high - low, 1e-9)
    return np.clip(np.rint((np.asarray(z, dtype=np.float64) - low) / span * 255), 0, 255).astype(np.uint8)


def discrete_colorscale(colours: list[str] | tuple[str, ...]) -> list[list]:
    """A plotly colorscale that maps integer ``i`` in [0, len-1] (cmin 0, cmax len-1) to ``colours[i]``."""
    n = len(colours)
    scale = []
    for i, c in enumerate(colours):
        lo, hi = max(i - 0.5, 0) / (n - 1), min(i + 0.5, n - 1) / (n - 1)
        scale += [[lo, c], [hi, c]]
    return scale


def frame_kinds(segments: list[dict], num_frames: int, span_key: str) -> list[str]:
    """The segment kind of every frame from ``{kind, <span_key>: [start, stop)}`` dicts."""
    kinds = [""] * num_frames
    for s in segments:
        a, b = s[span_key]
        kinds[a:b] = [s["kind"]] * (min(b, num_frames) - a)
    return kinds


def source_frames(segments: list[dict], num_frames: int, source_frames_count: int) -> np.ndarray:
    """For each output frame, the source frame it was made from, ``(T,) int64``: linear within each
    segment's ``output`` / ``source`` spans (a replanned motion segment may have another length)."""
    out = np.minimum(np.arange(num_frames), source_frames_count - 1)
    for s in segments:
        if "output" not in s or "source" not in s:
            continue
        (o0, o1), (s0, s1) = s["output"], s["source"]
        t = np.arange(o0, min(o1, num_frames))
        if len(t):
            frac = (t - o0) / max(o1 - o0 - 1, 1)
            out[t] = np.clip(np.rint(s0 + frac * (s1 - s0 - 1)), 0, source_frames_count - 1)
    return out


def colour_mode(config: ViewerConfig, episode) -> str:
    """The colour mode ``config`` asks for, ``auto`` resolved for ``episode``."""
    if config.colour != "auto":
        return config.colour
    if episode.point_label is not None:
        return "label"
    return "rgb" if episode.point_cloud.shape[-1] == 6 else "height"


def _colours(episode, mode: str, z_range: tuple[float, float]) -> np.ndarray:
    pc = episode.point_cloud
    if mode == "label":
        if episode.point_label is None:
            raise ValueError("colour label: the dataset has no data/point_label (use --colour rgb)")
        return np.minimum(episode.point_label, len(LABEL_PALETTE) - 1).astype(np.uint8)
    if mode == "rgb":
        if pc.shape[-1] != 6:
            raise ValueError("colour rgb: the point cloud has no rgb channels (use --colour label)")
        return rgb_indices(pc[..., 3:6])
    return height_indices(pc[..., 2] * 1000.0, *z_range)


def _palette(mode: str) -> Sequence[str] | str:
    return {"label": LABEL_PALETTE, "rgb": rgb_palette()}.get(mode, "Viridis")


def make_side(episode, title: str, mode: str, frame_of: np.ndarray, z_range: tuple[float, float]) -> Side:
    """A :class:`Side` of a ``dataset.Episode`` (world frame) drawn in colour ``mode``."""
    closed = episode.gripper_state() > 0.5 * (episode.attrs.gripper_open + episode.attrs.gripper_closed)
    if episode.attrs.gripper_closed < episode.attrs.gripper_open:
        closed = ~closed
    return Side(
        title=title,
        xyz_mm=quantise_mm(episode.point_cloud[..., :3]),
        colour=_colours(episode, mode, z_range),
        ee_mm=(episode.ee_poses()[:, :3, 3] * 1000.0).astype(np.float32),
        gripper_closed=closed,
        dock=np.asarray(episode.base_pose, dtype=np.float64),
        frame_of=np.asarray(frame_of),
        mode=mode,
    )


def _typed(a: np.ndarray):
    from _plotly_utils.utils import to_typed_array_spec  # plotly's own base64 typed-array encoder

    return to_typed_array_spec(np.ascontiguousarray(a))


def footprint_mm(dock: np.ndarray) -> np.ndarray:
    """Outline of the base footprint at ``dock`` (x, y m, yaw rad), then its heading arrow:
    ``(12, 3) float64`` world mm, NaN rows split the polyline."""
    h = FOOTPRINT_SIDE_M / 2
    square = [(-h, -h), (h, -h), (h, h), (-h, h), (-h, -h)]
    arrow = [
        (0, 0),
        (HEADING_M, 0),
        (HEADING_M * 0.7, HEADING_M * 0.2),
        (HEADING_M, 0),
        (HEADING_M * 0.7, -HEADING_M * 0.2),
    ]
    local = np.array(square + [(np.nan, np.nan)] + arrow + [(np.nan, np.nan)], dtype=np.float64)
    pts = np.c_[local, np.zeros(len(local)), np.ones(len(local))]
    world = (frames.se2_matrix(dock) @ pts.T).T[:, :3]
    return world * 1000.0


def camera_view(camera, centre_mm: np.ndarray, extent_mm: np.ndarray, aspect: np.ndarray) -> dict:
    """plotly ``scene.camera`` looking from a ``CameraSpec``'s pose (OpenCV axes: z forward, y down).

    centre_mm / extent_mm ``(3,)``: the scene box's centre and size (world mm); aspect ``(3,)``: its
    ``aspectratio``. plotly's camera coordinates put the box centre at 0 and scale each axis so that
    the whole range spans ``aspectratio`` units. plotly draws with a fixed 45 degree vertical field
    of view, so the eye moves back along the camera's ray until it sees as much as the camera does.
    """
    E = camera.extrinsic_matrix()
    eye_mm, forward, down = E[:3, 3] * 1000.0, E[:3, 2], E[:3, 1]
    dist = max(float(np.dot(centre_mm - eye_mm, forward)), 1.0)
    look_mm = eye_mm + forward * dist
    half_fov = np.arctan(camera.height / 2 / camera.intrinsic_matrix()[1, 1])
    eye_mm = look_mm - forward * dist * max(np.tan(half_fov) / np.tan(PLOTLY_HALF_FOV), 1.0)

    def norm(p: np.ndarray) -> dict:
        v = (p - centre_mm) / extent_mm * aspect
        return dict(zip("xyz", (round(float(x), 4) for x in v), strict=True))

    up = -down / extent_mm * aspect
    return {
        "eye": norm(eye_mm),
        "center": norm(look_mm),
        "up": dict(zip("xyz", (round(float(x), 4) for x in up / np.linalg.norm(up)), strict=True)),
    }


def _bounds(sides: list[Side]) -> tuple[np.ndarray, np.ndarray]:
    """The scene box over every frame of every side and the docks (world mm): low, high ``(3,)``."""
    pts = [s.xyz_mm.reshape(-1, 3) for s in sides] + [footprint_mm(s.dock) for s in sides]
    allp = np.concatenate([p[np.isfinite(p).all(axis=1)] for p in pts]).astype(np.float64)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.03 * (hi - lo).max() + 10.0
    return lo - pad, hi + pad


def _scene(lo: np.ndarray, hi: np.ndarray, domain: list[float], camera: dict | None) -> dict:
    ext = hi - lo
    aspect = ext / ext.max()
    scene = {
        "domain": {"x": domain, "y": [0.0, 0.94]},
        "aspectmode": "manual",
        "aspectratio": dict(zip("xyz", (float(a) for a in aspect), strict=True)),
    }
    for ax, a, b in zip("xyz", lo, hi, strict=True):
        scene[f"{ax}axis"] = {"range": [float(a), float(b)], "title": {"text": f"{ax} (mm)"}, "autorange": False}
    if camera is not None:
        scene["camera"] = camera
    return scene


def _cloud_trace(side: Side, scene: str, t: int, shared_colour: bool, name: str) -> dict:
    palette = _palette(side.mode)
    n_col = len(palette) - 1 if isinstance(palette, list | tuple) else 255
    colorscale = discrete_colorscale(palette) if isinstance(palette, list | tuple) else palette
    f = side.frame_of[t]
    xyz = side.xyz_mm[f]
    return {
        "type": "scatter3d",
        "mode": "markers",
        "scene": scene,
        "name": name,
        "showlegend": False,
        "hoverinfo": "x+y+z",
        "x": _typed(xyz[:, 0]),
        "y": _typed(xyz[:, 1]),
        "z": _typed(xyz[:, 2]),
        "marker": {
            "size": 2,
            "color": _typed(side.colour[0 if shared_colour else f]),
            "cmin": 0,
            "cmax": n_col,
            "colorscale": colorscale,
            "showscale": False,
        },
    }


def _ee_marker(side: Side, scene: str, t: int) -> dict:
    f = side.frame_of[t]
    p = side.ee_mm[f]
    return {
        "type": "scatter3d",
        "mode": "markers",
        "scene": scene,
        "showlegend": False,
        "name": "end effector",
        "x": [float(p[0])],
        "y": [float(p[1])],
        "z": [float(p[2])],
        "marker": {
            "size": 9,
            "symbol": "diamond",
            "color": "#000" if side.gripper_closed[f] else "#fff",
            "line": {"color": "#000", "width": 2},
        },
    }


def _line(
    points_mm: np.ndarray, scene: str, name: str, colour: str, dash: str = "solid", legend: bool = True, width: int = 4
) -> dict:
    p = np.round(points_mm, 1)
    return {
        "type": "scatter3d",
        "mode": "lines",
        "scene": scene,
        "name": name,
        "showlegend": legend,
        "legendgroup": name,
        "x": p[:, 0].tolist(),
        "y": p[:, 1].tolist(),
        "z": p[:, 2].tolist(),
        "line": {"color": colour, "width": width, "dash": dash},
        "hoverinfo": "name",
        "connectgaps": False,
    }


def _legend_swatches(mode: str, labels: np.ndarray, names: dict[int, str]) -> list[dict]:
    if mode != "label":
        return []
    out = []
    for lab in np.unique(labels).tolist():
        name = names.get(lab) or LABEL_NAMES.get(lab) or f"object (label {lab})"
        out.append(
            {
                "type": "scatter3d",
                "mode": "markers",
                "x": [None],
                "y": [None],
                "z": [None],
                "name": f"{lab}: {name}",
                "showlegend": True,
                "scene": "scene",
                "marker": {"size": 8, "color": LABEL_PALETTE[min(lab, len(LABEL_PALETTE) - 1)]},
            }
        )
    return out


def _frame_title(t: int, num: int, kind: str, src_t: int | None, closed: bool, note: str) -> str:
    src = f" · source frame {src_t}" if src_t is not None else ""
    grip = "closed" if closed else "open"
    return f"frame {t}/{num - 1} · <b>{kind or '?'}</b>{src} · gripper {grip}{note}"


def _static_traces(out: Side, source: Side | None, scenes: list[str], tag: str) -> list[dict]:
    """EE paths and dock footprints of each panel (the other panel's dock dashed, so the move shows)."""
    data = []
    sides = [out] + ([source] if source is not None else [])
    for side, scene in zip(sides, scenes, strict=True):
        name, colour = (tag, SYNTH_COLOUR) if side is out else ("source", "#444")
        data.append(_line(side.ee_mm, scene, f"EE path ({name})", colour))
        data.append(_line(footprint_mm(side.dock), scene, f"dock ({name})", colour if side is out else "#000", width=6))
        other = source if side is out else out
        if other is not None:
            data.append(_line(footprint_mm(other.dock), scene, "other dock", "#888", dash="dash", legend=False))
    return data


def _frames(
    sides: list[Side],
    scenes: list[str],
    shared: list[bool],
    animated: list[int],
    kinds: list[str],
    heading: str,
    notes: list[str],
) -> list[dict]:
    out, source = sides[0], sides[1] if len(sides) > 1 else None
    num = len(out.frame_of)
    frames = []
    for t in range(num):
        traces = []
        for side, scene, sh in zip(sides, scenes, shared, strict=True):
            c = _cloud_trace(side, scene, t, sh, side.title)
            # a frame only replaces what changes: the palette stays from the first frame's trace, and so
            # does the colour array when one serves every frame
            c["marker"] = {} if sh else {"color": c["marker"]["color"]}
            traces += [c, _ee_marker(side, scene, t)]
        src_t = int(source.frame_of[t]) if source is not None else None
        title = _frame_title(t, num, kinds[t], src_t, bool(out.gripper_closed[out.frame_of[t]]), notes[t])
        frames.append(
            {
                "name": str(t),
                "data": traces,
                "traces": animated,
                "layout": {"title": {"text": f"{heading}<br><sub>{title}</sub>"}},
            }
        )
    return frames


def _controls(kinds: list[str]) -> dict:
    """The time slider (one step per frame, labelled with its segment kind) and the play / pause buttons."""
    still = {"mode": "immediate", "frame": {"duration": 0, "redraw": True}, "transition": {"duration": 0}}
    steps = [{"label": f"{t} {k}", "method": "animate", "args": [[str(t)], still]} for t, k in enumerate(kinds)]
    play = {"frame": {"duration": PLAY_FRAME_MS, "redraw": True}, "fromcurrent": True, "transition": {"duration": 0}}
    pause = {"mode": "immediate", "frame": {"duration": 0, "redraw": False}}
    return {
        "sliders": [
            {
                "active": 0,
                "steps": steps,
                "x": 0.12,
                "len": 0.86,
                "y": 0.02,
                "pad": {"t": 10},
                "currentvalue": {"prefix": "frame ", "font": {"size": 13}},
            }
        ],
        "updatemenus": [
            {
                "type": "buttons",
                "direction": "left",
                "x": 0.0,
                "y": 0.02,
                "xanchor": "left",
                "yanchor": "top",
                "pad": {"t": 10},
                "buttons": [
                    {"label": "▶ play", "method": "animate", "args": [None, play]},
                    {"label": "❚❚", "method": "animate", "args": [[None], pause]},
                ],
            }
        ],
    }


def build_figure(
    out: Side,
    kinds: list[str],
    *,
    source: Side | None = None,
    tag: str = "synthesized",
    label_names: dict[int, str] | None = None,
    camera=None,
    heading: str = "",
    notes: list[str] | None = None,
) -> dict:
    """The plotly figure (a dict, ready for ``plotly.io.to_html(validate=False)``).

    out / source: the panels (source may be None); tag: what ``out`` is called in the legend;
    kinds: segment kind per slider step; camera: a ``CameraSpec`` or None; notes: an extra remark
    per slider step (e.g. replay success).
    """
    sides = [out] + ([source] if source is not None else [])
    lo, hi = _bounds(sides)
    cam = camera_view(camera, (lo + hi) / 2, hi - lo, (hi - lo) / (hi - lo).max()) if camera is not None else None
    shared = [bool((s.colour == s.colour[:1]).all()) for s in sides]
    scenes = ["scene", "scene2"][: len(sides)]
    domains = [[0.0, 0.5], [0.5, 1.0]] if source is not None else [[0.0, 1.0]]
    data: list[Any] = []
    animated: list[int] = []
    for side, scene, sh in zip(sides, scenes, shared, strict=True):
        animated += [len(data), len(data) + 1]
        data += [_cloud_trace(side, scene, 0, sh, side.title), _ee_marker(side, scene, 0)]
    data += _static_traces(out, source, scenes, tag)
    data += _legend_swatches(out.mode, out.colour, label_names or {})
    frames = _frames(sides, scenes, shared, animated, kinds, heading, notes or [""] * len(out.frame_of))
    annotations = [
        {
            "text": s.title,
            "showarrow": False,
            "xref": "paper",
            "yref": "paper",
            "x": sum(d) / 2,
            "y": 0.97,
            "xanchor": "center",
            "font": {"size": 13},
        }
        for s, d in zip(sides, domains, strict=True)
    ]
    layout = {
        "title": {"text": frames[0]["layout"]["title"]["text"] if frames else heading, "x": 0.01},
        "margin": {"l": 0, "r": 0, "t": 80, "b": 0},
        "height": 760,
        "annotations": annotations,
        "legend": {"x": 0.0, "y": 0.9, "bgcolor": "rgba(255,255,255,0.7)"},
        "uirevision": "keep",
    }
    layout |= _controls(kinds)
    for scene, d in zip(scenes, domains, strict=True):
        layout[scene] = _scene(lo, hi, d, cam)
    return {"data": data, "layout": layout, "frames": frames}


def write_html(figure: dict, out_path: str | os.PathLike) -> Path:
    """Write ``figure`` as one self-contained HTML file (plotly.js inline): temp name, then rename."""
    import plotly.io as pio

    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    html = pio.to_html(
        figure,
        include_plotlyjs=True,
        full_html=True,
        validate=False,
        auto_play=False,
        div_id="viewer",
        config={"responsive": True, "displaylogo": False},
    )
    write_text_atomic(out, html)
    return out
