"""One self-contained HTML report of a pipeline run, readable offline.

:func:`write_report` reads a run folder written by
:meth:`ctkit.pipeline.Pipeline.save` (``provenance.json``, ``report_data.npz``,
the surfaces, the mesh, the FE result) and writes one HTML file holding
everything: tables, figures as inline PNG, and one interactive 3-D scene as
an offline vtk.js document (:mod:`ctkit.vtkjs`, about 1 MB) in an ``<iframe srcdoc>``. It
loads nothing from the network. The input is described by its size, spacing,
HU statistics and file hashes only; no patient field reaches the report (the
readers never keep them, and the report never shows input paths).
"""

from __future__ import annotations

import base64
import html
import io
import json
import os
from pathlib import Path

import numpy as np

from ._atomic import atomic_path
from .errors import InputError, MissingDependencyError
from .render import draw_letters

__all__ = ["write_report", "build_report", "load_run", "Scene3D", "scene", "export_notebook"]

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;max-width:1100px;
color:#222;line-height:1.4;padding:0 1em}
h1{font-size:1.6em}h2{font-size:1.25em;border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.8em}
table{border-collapse:collapse;margin:.5em 0;font-size:.9em}td,th{border:1px solid #ddd;padding:.25em .6em;
text-align:left;vertical-align:top}th{background:#f4f4f4}img{max-width:100%}
.note{color:#555;font-size:.9em}code{background:#f4f4f4;padding:0 .2em}
details{margin:.4em 0}iframe{border:1px solid #ccc;width:100%;height:520px}
"""


# --------------------------------------------------------------------------- reading a run


def load_run(run_dir) -> dict:
    """The pieces of a run folder the report uses (missing optional files are ``None``).

    A file that is there but cannot be read (damaged, edited by hand) is an
    ``InputError`` naming it and saying how to get it back.
    """
    d = Path(run_dir)
    if not d.is_dir():
        raise InputError(f"{d}: not a folder; give the output folder of `ctkit run` / Pipeline.save")
    prov_path = d / "provenance.json"
    if not prov_path.is_file():
        raise InputError(f"{d}: no provenance.json; give the output folder of `ctkit run` / Pipeline.save")
    again = "run the pipeline again (ctkit run with the same --out) to rewrite the folder"
    run = {"dir": d, "provenance": _read_json(prov_path, again)}
    if not isinstance(run["provenance"], dict):
        raise InputError(f"{prov_path}: is not a ctkit provenance record (a JSON object); {again}")
    npz = d / "report_data.npz"
    run["arrays"] = None
    if npz.is_file():
        try:
            with open(npz, "rb") as fh, np.load(fh, allow_pickle=False) as z:
                run["arrays"] = {k: z[k] for k in z.files}
        except Exception as exc:  # zipfile, zlib, numpy format errors all mean the same here
            raise InputError(f"{npz}: is damaged ({type(exc).__name__}); {again}") from None
    for name in ("surface_raw.vtp", "surface.vtp", "mesh.vtu", "fe.vtu"):
        p = d / name
        run[name] = _read_mesh(p, again) if p.is_file() else None
    fe = d / "fe.json"
    run["fe"] = _read_json(fe, again) if fe.is_file() else None
    return run


def _read_json(path: Path, again: str):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"{path}: is damaged (not valid JSON: {str(exc)[:80]}); {again}") from None


def _read_mesh(path: Path, again: str):
    from ._quiet import read_mesh

    mesh = read_mesh(path)
    if mesh is None:
        raise InputError(f"{path}: is damaged or empty (no points could be read); {again}")
    return mesh


# --------------------------------------------------------------------------- figures


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _figure(w, h, n=1):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, n, squeeze=False)[0]
    return fig, axes


def _img(b64: str, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{b64}">'


def _fig_slices(a: dict) -> str:
    fig, axes = _figure(12, 4.2, 3)
    for ax, name in zip(axes, ("axial", "coronal", "sagittal")):
        ax.imshow(a[f"ct_{name}"], cmap="gray", vmin=-500, vmax=1300, aspect=float(a[f"aspect_{name}"]),
                  interpolation="nearest")
        if f"labels_{name}" in a:
            lab = a[f"labels_{name}"].astype(float)
            ax.imshow(np.ma.masked_equal(lab, 0), cmap="autumn", alpha=0.45, aspect=float(a[f"aspect_{name}"]),
                      interpolation="nearest", vmin=0, vmax=max(1.0, float(lab.max())))
        if f"letters_{name}" in a:  # runs saved before the letters were recorded have none
            draw_letters(ax, dict(zip(("left", "right", "top", "bottom"), (str(x) for x in a[f"letters_{name}"]))))
        ax.set_title(name)
        ax.set_axis_off()
    fig.tight_layout()
    return _png(fig)


def _fig_snake(a: dict) -> str:
    """The snake on one axial slice at up to six recorded iterations (the paper's Figure 3)."""
    frames, its = a["snake_frames"], a["snake_iterations"]
    pick = np.unique(np.linspace(0, len(its) - 1, min(6, len(its))).round().astype(int))
    fig, axes = _figure(2.4 * len(pick), 2.8, len(pick))
    for ax, i in zip(axes, pick):
        ax.imshow(a["snake_ct"], cmap="gray", vmin=-500, vmax=1300, aspect=float(a["snake_aspect"]),
                  interpolation="nearest")
        if frames[i].any():
            ax.contour(frames[i] > 0, [0.5], colors="red", linewidths=0.8)
        ax.set_title(f"t = {int(its[i])}" + (" (end)" if i == len(its) - 1 else ""))
        ax.set_axis_off()
    fig.tight_layout()
    return _png(fig)


def _fig_hu(a: dict) -> str:
    fig, (ax,) = _figure(6, 2.8)
    edges, counts = a["hu_edges"], a["hu_counts"]
    ax.bar(edges[:-1], np.maximum(counts, 0.8), width=np.diff(edges), align="edge", color="0.45")
    ax.set_yscale("log")
    ax.set_xlabel("HU")
    ax.set_ylabel("voxels")
    fig.tight_layout()
    return _png(fig)


def _hist(values, xlabel, *, limits=(), log=True, w=4.0, h=2.8):
    fig, (ax,) = _figure(w, h)
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    ax.hist(v, bins=50, color="0.4")
    for lim in limits:
        ax.axvline(lim, color="red", lw=1)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("elements")
    fig.tight_layout()
    return _png(fig)


#: Where the report's 3-D pictures look from (world LPS): the patient's left, in front and above, upright
#: (+z up): a skull shows its face and a vertebra its body, as an anatomy atlas draws them.
VIEW_FROM = (1.0, -1.0, 0.6)


def _view(pl) -> None:
    pl.view_vector(VIEW_FROM, viewup=(0.0, 0.0, 1.0))


def _render(meshes, *, window=(900, 420), titles=()) -> str:
    """Off-screen pictures side by side; ``meshes`` is a list of (mesh, kwargs)."""
    import pyvista as pv

    pl = pv.Plotter(off_screen=True, shape=(1, len(meshes)), window_size=window)
    for i, (m, kw) in enumerate(meshes):
        pl.subplot(0, i)
        pl.add_mesh(m, **kw)
        if i < len(titles):
            pl.add_text(titles[i], font_size=10)
        _view(pl)
    pl.link_views()
    img = pl.screenshot(return_img=True)
    pl.close()
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _scene_html(mesh, scalars=None, cmap="viridis") -> str:
    """The offline vtk.js document of one scene (:func:`ctkit.vtkjs.vtkjs_document`)."""
    import pyvista as pv

    from .vtkjs import vtkjs_document

    pl = pv.Plotter(off_screen=True, window_size=(800, 500))
    try:
        kw = dict(scalars=scalars, cmap=cmap) if scalars is not None else dict(color="ivory")
        pl.add_mesh(mesh, smooth_shading=True, **kw)
        _view(pl)
        return vtkjs_document(pl.render_window, title="3-D scene")
    except MissingDependencyError as exc:
        raise MissingDependencyError(f"the report's 3-D scene: {exc}") from None
    finally:
        pl.close()


class Scene3D:
    """An interactive 3-D scene as offline vtk.js HTML, shown inline by notebooks and kept by exports.

    Displaying it in a notebook (its ``_repr_html_``) puts the whole viewer in
    the cell's output (an ``<iframe srcdoc>``, about 1 MB), so an executed
    notebook exported with :func:`export_notebook` keeps a scene that turns
    in the browser with no kernel and no network.

    Attributes
    ----------
    html : str
        The viewer as one HTML document.
    """

    def __init__(self, html_doc: str, *, title: str = "3-D scene", height: int = 520):
        self.html = html_doc
        self.title = title
        self.height = int(height)

    def _repr_html_(self) -> str:
        return (f'<iframe class="ctkit-scene" title="{html.escape(self.title)}" '
                f'style="border:1px solid #ccc;width:100%;height:{self.height}px" '
                f'srcdoc="{html.escape(self.html, quote=True)}"></iframe>')

    def __repr__(self) -> str:
        return f"Scene3D({self.title!r}, {len(self.html) / 1e6:.1f} MB of vtk.js)"


def scene(mesh, *, scalars: str | None = None, cmap: str = "viridis", title: str = "3-D scene") -> Scene3D:
    """An offline interactive 3-D view of ``mesh`` for a notebook cell or a report.

    Parameters
    ----------
    mesh : pyvista.DataSet
        A surface or a volume mesh (world mm).
    scalars : str, optional
        Point or cell array to colour by; default a plain ivory surface.
    cmap : str
        Matplotlib colour map name.
    title : str
        The frame's title (accessibility, tests).

    Returns
    -------
    Scene3D

    Examples
    --------
    >>> import pyvista as pv
    >>> s = scene(pv.Sphere(radius=5.0))
    >>> "<iframe" in s._repr_html_()
    True
    """
    return Scene3D(_scene_html(mesh, scalars=scalars, cmap=cmap), title=title)


# --------------------------------------------------------------------------- notebooks

#: Blocks of nbconvert's "lab" template that load scripts from CDNs: emptied for an offline file.
_OFFLINE_TEMPLATE = """{%- extends 'lab/index.html.j2' -%}
{%- block html_head_js_requirejs -%}{%- endblock html_head_js_requirejs -%}
{%- block html_head_js_mathjax -%}{%- endblock html_head_js_mathjax -%}
{%- block html_head_js_mermaidjs -%}{%- endblock html_head_js_mermaidjs -%}
{%- block jupyter_widgets -%}{%- endblock jupyter_widgets -%}
"""

_WIDGET_VIEW = "application/vnd.jupyter.widget-view+json"


def export_notebook(notebook, out=None, *, execute: bool = True, timeout: float = 600.0,
                    kernel_name: str = "python3", env: dict | None = None) -> Path:
    """A notebook as one self-contained HTML report that opens offline.

    The notebook is executed headless (``nbclient``; off-screen VTK), then
    converted by ``jupyter nbconvert``'s HTML exporter with its ``lab``
    template, images embedded, and every script the template would load from
    a CDN (require.js, MathJax, Mermaid, the widget manager) left out. Live
    widget views need a kernel, so each is replaced by the static picture its
    widget exported (the ctkit widgets export a PNG); 3-D scenes shown with
    :func:`scene` stay interactive (offline vtk.js). Formulas in Markdown
    appear as their TeX source.

    Parameters
    ----------
    notebook : path
        The ``.ipynb`` file (not modified).
    out : path, optional
        The HTML file; default next to the notebook with ``.html``. Written atomically.
    execute : bool
        Run the notebook first (from its own folder); ``False`` converts the
        stored outputs.
    timeout : float
        Seconds allowed per cell.
    kernel_name : str
    env : dict, optional
        Extra environment variables for the kernel (e.g. ``{"CTKIT_SMALL": "1"}``).

    Returns
    -------
    pathlib.Path
        The HTML file.

    Raises
    ------
    InputError
        The file is not a readable notebook, or a cell failed (the message
        names the cell and quotes the error).
    """
    import tempfile

    try:
        import nbformat
        from nbconvert import HTMLExporter
    except ImportError as exc:
        raise MissingDependencyError(f"exporting notebooks needs nbconvert: pip install nbconvert ({exc})") from None
    src = Path(notebook)
    if not src.is_file():
        raise InputError(f"{src}: no such notebook")
    try:
        nb = nbformat.read(str(src), as_version=4)
    except Exception as exc:  # noqa: BLE001 - any parse failure is the user's file
        raise InputError(f"{src}: not a readable Jupyter notebook ({type(exc).__name__}: {exc})") from None
    target = Path(out) if out is not None else src.with_suffix(".html")
    if target.resolve() == src.resolve():
        raise InputError(f"{target}: the report would overwrite the notebook; give another output path")
    if execute:
        from nbclient import NotebookClient
        from nbclient.exceptions import CellExecutionError

        saved = dict(os.environ)
        os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
        os.environ["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"  # figures into the outputs
        if not os.environ.get("DISPLAY"):
            os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
        os.environ.update({k: str(v) for k, v in (env or {}).items()})
        try:
            NotebookClient(nb, timeout=timeout, kernel_name=kernel_name,
                           resources={"metadata": {"path": str(src.resolve().parent)}}).execute()
        except CellExecutionError as exc:
            cell = next((i for i, c in enumerate(nb.cells) if any(
                o.get("output_type") == "error" for o in c.get("outputs", []))), None)
            where = f"cell {cell}" if cell is not None else "a cell"
            raise InputError(f"{src}: {where} failed while executing the notebook, so no report was written: "
                             f"{exc.ename}: {exc.evalue}"[:800]) from None
        finally:
            os.environ.clear()
            os.environ.update(saved)
    nb.metadata.pop("widgets", None)
    for cell in nb.cells:
        for o in cell.get("outputs", []):
            data = o.get("data")
            if data and _WIDGET_VIEW in data:
                data.pop(_WIDGET_VIEW)
                if len(data) == 1 and "text/plain" in data:
                    data["text/plain"] = "[interactive widget: run the notebook to use it]"
    with tempfile.TemporaryDirectory(prefix="ctkit-nbconvert-") as tdir:
        tpl = Path(tdir) / "ctkit_offline.html.j2"
        tpl.write_text(_OFFLINE_TEMPLATE, encoding="utf-8")
        exporter = HTMLExporter(template_file=str(tpl), extra_template_basedirs=[tdir], embed_images=True)
        body, _ = exporter.from_notebook_node(nb)
    with atomic_path(target) as tmp:
        tmp.write_text(body, encoding="utf-8")
    return target


# --------------------------------------------------------------------------- tables


def _table(rows, head=None) -> str:
    out = ["<table>"]
    if head:
        out.append("<tr>" + "".join(f"<th>{html.escape(str(h))}</th>" for h in head) + "</tr>")
    for r in rows:
        out.append("<tr>" + "".join(f"<td>{html.escape(_fmt(c))}</td>" for c in r) + "</tr>")
    out.append("</table>")
    return "".join(out)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        return "(" + ", ".join(_fmt(x) for x in v) + ")"
    if v is None:
        return "-"
    if isinstance(v, dict):
        return json.dumps(v)
    return str(v)


# --------------------------------------------------------------------------- the report


def _fig_patches(step_path: Path) -> str:
    """The patch layout: the solid's patches (ivory) with their boundary curves drawn on them."""
    from .solid import read_step

    import pyvista as pv
    from PIL import Image

    model = read_step(step_path)
    pl = pv.Plotter(off_screen=True, window_size=(700, 450))
    try:
        skin = pl.add_mesh(model.tessellate(samples=4), color="ivory", smooth_shading=True)
        # the patches drawn a little behind their boundary curves, so that the curves are not half hidden
        skin.mapper.SetResolveCoincidentTopologyToPolygonOffset()
        skin.mapper.SetRelativeCoincidentTopologyPolygonOffsetParameters(2.0, 2.0)
        pl.add_mesh(model.boundaries(points_per_edge=6), color="black", line_width=1.5)
        pl.add_text(f"{model.n_patches} B-spline patches, {len(model.names)} part(s)", font_size=10)
        _view(pl)
        img = pl.screenshot(return_img=True)
    finally:
        pl.close()
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _solid_section(info: dict, step_path: Path) -> list[str]:
    out = ["<h2>Solid model</h2>"]
    status = info.get("status")
    if status != "completed":
        out.append(f"<p class='note'>solid stage {html.escape(str(status))}: "
                   f"{html.escape(str(info.get('reason', '')))}</p>")
        return out

    def three(d, prefix=""):
        if not d:
            return None
        return " / ".join(f"{d.get(prefix + k, float('nan')):.3f}" for k in ("mean_mm", "p95_mm", "max_mm"))

    dev, seam = info.get("deviation") or {}, info.get("seam_angle_deg") or {}
    ve, ae = info.get("volume_error"), info.get("area_error")
    rows = [("solids / patches", f"{info.get('n_solids')} / {info.get('n_patches')}"),
            ("valid (OpenCascade) / closed", f"{info.get('is_valid')} / {info.get('is_closed')}"),
            ("volume mm^3 (vs surface)", f"{info.get('volume_mm3', 0):.1f}"
             + (f" ({100 * ve:+.3f} %)" if ve is not None else "")),
            ("area mm^2 (vs surface)", f"{info.get('area_mm2', 0):.1f}" + (f" ({100 * ae:+.3f} %)" if ae is not None
                                                                             else "")),
            ("deviation solid to surface, mean / 95% / max mm", three(dev)),
            ("deviation surface to solid, mean / 95% / max mm", three(dev, "reverse_")),
            ("tolerance mm", info.get("tolerance_mm")),
            ("seam angle (G1), mean / 95% / max deg",
             " / ".join(f"{seam.get(k, float('nan')):.2f}" for k in ("mean", "p95", "max")) if seam else None)]
    for name, part in (info.get("parts") or {}).items():
        rows.append((f"{name}: layout", f"{part.get('layout_method')}, {part.get('n_patches')} patches of about "
                     f"{part.get('patch_size_mm', float('nan')):.2f} mm, {part.get('refinements')} refinement(s), "
                     f"within tolerance {part.get('within_tolerance')}"))
    out.append(_table(rows, ("", "")))
    if step_path.is_file():
        try:
            out.append("<h3>Patch layout (boundaries of the B-spline patches on the bone)</h3>"
                       + _img(_fig_patches(step_path), "patch layout"))
        except Exception as exc:  # noqa: BLE001 - a missing picture must not lose the report
            out.append(f"<p class='note'>patch layout not drawn: {html.escape(str(exc))}</p>")
        out.append("<p class='note'>model.step (STEP AP214, mm, one body per part) opens in FreeCAD, "
                   "SolidWorks, ABAQUS/CAE and Gmsh.</p>")
    return out


def build_report(run_dir, *, scene: bool = True) -> str:
    """The report of a run folder as one HTML string (see :func:`write_report`)."""
    from . import mesh as ctmesh

    run = load_run(run_dir)
    prov = run["provenance"]
    parts = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>ctkit report</title>"
             f"<style>{_CSS}</style></head><body>",
             "<h1>ctkit run report</h1>",
             f"<p class='note'>ctkit {html.escape(str(prov.get('ctkit')))}; run started "
             f"{html.escape(str(prov.get('run', {}).get('started_utc', '?')))} (UTC). This file is self-contained "
             "and opens offline.</p>"]

    # input
    parts.append("<h2>Input</h2>")
    s = prov.get("input_summary") or {}
    fp = prov.get("input") or {}
    rows = [("source kind", fp.get("kind")), ("files", fp.get("n_files")), ("bytes", fp.get("bytes")),
            ("SHA-256", fp.get("sha256"))]
    if s:
        rows += [("size (x, y, z) voxels", s.get("size")), ("spacing (x, y, z) mm", s.get("spacing")),
                 ("extent (x, y, z) mm", s.get("extent_mm")), ("pixel type", s.get("pixel_type")),
                 ("HU range", f"{s.get('hu_min')} .. {s.get('hu_max')} (mean {s.get('hu_mean', 0):.1f})"),
                 ("HU percentiles", ", ".join(f"p{k}={v:g}" for k, v in (s.get("hu_percentiles") or {}).items()))]
        for k, v in (s.get("metadata") or {}).items():
            rows.append((k, v))
    parts.append(_table(rows, ("", "")))
    parts.append("<p class='note'>Only the kept metadata is shown (modality, series description, scanner); "
                 "patient fields are never read into ctkit, and input paths are not recorded.</p>")
    a = run["arrays"]
    if a is not None:
        parts.append("<h3>Mid-planes with the segmentation</h3>" + _img(_fig_slices(a), "mid-plane slices"))
        parts.append("<h3>HU histogram</h3>" + _img(_fig_hu(a), "HU histogram"))
        if "snake_frames" in a and len(a["snake_iterations"]):
            parts.append("<h3>Snake evolution (region competition, iterations t)</h3>"
                         + _img(_fig_snake(a), "snake evolution"))

    # parameters
    parts.append("<h2>Parameters</h2>")
    prm = prov.get("params", {})
    rows = [(f"{stage}.{k}", v) for stage, table in prm.items() for k, v in table.items()]
    parts.append(_table(rows, ("parameter", "value")))

    # stages
    parts.append("<h2>Stages</h2>")
    rows = [(st["stage"], st["step"], st["source"], st["seconds"], st.get("peak_mb"), st["key"][:12])
            for st in prov.get("steps", [])]
    parts.append(_table(rows, ("stage", "step", "result from", "time (s)", "peak memory (MB)", "cache key")))

    # surface
    raw, adj = run["surface_raw.vtp"], run["surface.vtp"]
    if adj is not None:
        parts.append("<h2>Surface</h2>")
        if raw is not None:
            from .surface import surface_report

            r = surface_report(adj, reference=raw, self_intersections=True).to_dict()
            ref = r.get("reference") or {}
            rows = [("triangles", r.get("n_triangles")), ("area mm^2", r.get("area_mm2")),
                    ("volume mm^3", r.get("volume_mm3")), ("closed", r.get("is_closed")),
                    ("manifold", r.get("is_manifold")), ("self-intersections", r.get("n_self_intersections")),
                    ("components", r.get("n_components")),
                    ("distance to raw surface, mean / 95% / max mm",
                     f"{ref.get('mean_mm', float('nan')):.3f} / {ref.get('p95_mm', float('nan')):.3f} / "
                     f"{ref.get('max_mm', float('nan')):.3f}" if ref else None),
                    ("volume change vs raw", f"{100 * ref['volume_error']:+.2f} %" if ref.get("volume_error")
                     is not None else None)]
            parts.append(_table(rows, ("", "")))
        if raw is not None:
            try:
                dist = adj.compute_implicit_distance(raw)
                dist["distance to raw (mm)"] = np.abs(dist["implicit_distance"])
                b64 = _render([(raw, dict(color="ivory")),
                               (dist, dict(scalars="distance to raw (mm)", cmap="magma"))],
                              titles=(f"marching cubes: {raw.n_cells} triangles",
                                      f"adjusted: {adj.n_cells} triangles"))
                parts.append("<h3>Before and after adjustment (colour: distance to the raw surface)</h3>"
                             + _img(b64, "surface before and after"))
            except Exception as exc:  # noqa: BLE001 - a missing picture must not lose the report
                parts.append(f"<p class='note'>surface pictures not drawn: {html.escape(str(exc))}</p>")

    # solid model
    sstep = next((st for st in prov.get("steps", []) if st["step"] == "solid"), None)
    if sstep is not None:
        parts.extend(_solid_section(sstep["info"], Path(run_dir) / "model.step"))

    # mesh
    tets = run["mesh.vtu"]
    if tets is not None:
        parts.append("<h2>Volume mesh</h2>")
        q = ctmesh.check_mesh(tets)
        parts.append("<h3>Element quality (ABAQUS Verify Mesh limits, the paper's Table 2)</h3>")
        parts.append(q._repr_html_())
        crit = q.criteria
        hists = [_hist(q.metrics["shape_factor"], "shape factor", limits=[crit.shape_factor_min]),
                 _hist(q.metrics["aspect_ratio"], "aspect ratio", limits=[crit.aspect_ratio_max]),
                 _hist(q.metrics["min_dihedral"], "min dihedral angle (deg)"),
                 _hist(q.metrics["min_face_angle"], "min face angle (deg)", limits=[crit.face_angle_min])]
        parts.append("<div>" + "".join(_img(h, "quality histogram") for h in hists) + "</div>")
        mstep = next((st for st in prov.get("steps", []) if st["step"] == "mesh"), None)
        if mstep and mstep["info"].get("meshing"):
            m = mstep["info"]["meshing"]
            parts.append(f"<details><summary>meshing record</summary><pre>{html.escape(json.dumps(m, indent=1))}"
                         "</pre></details>")
        if "E" in tets.cell_data:
            E = np.asarray(tets.cell_data["E_element"] if "E_element" in tets.cell_data else tets.cell_data["E"])
            parts.append("<h3>Elastic modulus</h3>" + _img(_hist(E, "E (MPa)", log=False, w=6), "E distribution"))
            from .mesh.grid import text_field

            for key in ("material_law", "material_calibration", "material_method"):
                text = text_field(tets, key)  # a .vtu keeps strings as bytes
                if text and text[0]:
                    parts.append(f"<p class='note'>{html.escape(text[0])}</p>")

    # fe
    fe = run["fe"]
    if fe is not None:
        parts.append("<h2>Compression test</h2>")
        parts.append(_table([(k, v) for k, v in fe.items()], ("", "")))
        fm = run["fe.vtu"]
        if fm is not None and "von_mises" in fm.point_data:
            vm = np.asarray(fm.point_data["von_mises"])
            parts.append(_img(_hist(vm, "von Mises stress at nodes (MPa)", w=6), "von Mises histogram"))
            try:
                b64 = _render([(fm, dict(scalars="von_mises", cmap="inferno",
                                         clim=[0, float(np.nanpercentile(vm, 99))]))], window=(700, 450),
                              titles=("von Mises stress (MPa)",))
                parts.append(_img(b64, "von Mises stress"))
            except Exception as exc:  # noqa: BLE001
                parts.append(f"<p class='note'>von Mises picture not drawn: {html.escape(str(exc))}</p>")

    # 3-D scene
    if scene and (tets is not None or adj is not None):
        if tets is not None and "E" in tets.cell_data:
            shown, scalars, what = tets.extract_surface(algorithm="dataset_surface"), "E", \
                "mesh surface coloured by E (MPa)"
        else:
            shown, scalars, what = adj, None, "adjusted surface"
        parts.append("<h2>3-D view</h2>")
        try:
            doc = _scene_html(shown, scalars=scalars)
        except MissingDependencyError as exc:
            parts.append(f"<p class='note'>{html.escape(str(exc))}</p>")
        else:
            parts.append(f"<p class='note'>{html.escape(what)}; drag to rotate (vtk.js, offline).</p>")
            parts.append(f'<iframe id="scene3d" title="3-D scene" srcdoc="{html.escape(doc, quote=True)}">'
                         "</iframe>")

    # provenance
    parts.append("<h2>Provenance</h2>")
    rows = [("packages", prov.get("packages")), ("platform", prov.get("platform")), ("threads", prov.get("threads")),
            ("counts", prov.get("counts")), ("run", prov.get("run"))]
    parts.append(_table(rows, ("", "")))
    nd = prov.get("nondeterministic") or {}
    if nd:
        parts.append("<p>Run-to-run variation:</p><ul>" + "".join(
            f"<li><b>{html.escape(k)}</b>: {html.escape(v)}</li>" for k, v in nd.items()) + "</ul>")
    if prov.get("edit_log"):
        steps = prov["edit_log"].get("steps", [])
        parts.append(f"<p>Edit log: {len(steps)} steps ({', '.join(html.escape(s['op']) for s in steps)}).</p>")
    parts.append("<details><summary>provenance.json</summary><pre>"
                 + html.escape(json.dumps(prov, indent=1)) + "</pre></details>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_report(run_dir, path=None, *, scene: bool = True) -> Path:
    """Write the HTML report of a run folder (default ``<run_dir>/report.html``), atomically.

    Parameters
    ----------
    run_dir : path
        Folder written by :meth:`ctkit.pipeline.Pipeline.save`.
    path : path, optional
        The HTML file.
    scene : bool
        Embed the interactive 3-D scene (about 1 MB of vtk.js).

    Returns
    -------
    pathlib.Path
    """
    target = Path(path) if path is not None else Path(run_dir) / "report.html"
    text = build_report(run_dir, scene=scene)
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return target
