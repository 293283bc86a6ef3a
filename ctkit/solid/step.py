"""STEP files of solid models: one named body per part, millimetres, written atomically."""

from __future__ import annotations

import os
from pathlib import Path

from .._atomic import atomic_path
from ..errors import InputError, ParameterError
from . import occ as _occ
from .model import SolidModel

__all__ = ["write_step", "read_step"]

_SCHEMAS = {"AP214": "AP214IS", "AP242": "AP242DIS", "AP203": "AP203"}


def _solids(solid) -> dict:
    if isinstance(solid, SolidModel):
        return dict(solid.solids)
    if isinstance(solid, dict):
        bad = {str(k): type(v).__name__ for k, v in solid.items() if not hasattr(v, "ShapeType")}
        if bad:
            raise ParameterError(
                "solid: a dict must map part names to OpenCascade solids (a SolidModel's .solids), but "
                + ", ".join(f"{k!r} is a {t}" for k, t in list(bad.items())[:3]) + (" ..." if len(bad) > 3 else "")
            )
        return dict(solid)
    if hasattr(solid, "ShapeType"):
        found = _occ.solids_of(solid)
        if not found:
            raise ParameterError("the shape holds no solid; write_step writes closed solids")
        if len(found) == 1:
            return {"part1": found[0]}
        return {f"part{i + 1}": s for i, s in enumerate(found)}
    raise ParameterError(
        f"solid must be a ctkit.solid.SolidModel, an OpenCascade shape or a dict name -> solid, got {type(solid).__name__}"
    )


def write_step(solid, path: str | os.PathLike, *, schema: str = "AP214") -> Path:
    """Write solids to a STEP file, one named body per part, lengths in millimetres.

    Parameters
    ----------
    solid : SolidModel, OCP TopoDS_Shape or dict of str to TopoDS_Solid
        What to write; a model's part names become the bodies' names.
    path : str or os.PathLike
        Output file (``.step`` or ``.stp``); written to a temporary file beside
        it, then renamed.
    schema : {"AP214", "AP242", "AP203"}
        STEP application protocol.

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import tempfile, pathlib, pyvista as pv
    >>> from ctkit.solid import fit_nurbs, read_step, write_step
    >>> model = fit_nurbs(pv.Sphere(radius=5.0, theta_resolution=40, phi_resolution=40), patch_size_mm=3.0)
    >>> out = write_step(model, pathlib.Path(tempfile.mkdtemp()) / "ball.step")
    >>> read_step(out).names
    ['part1']
    """
    target = Path(path)
    if target.suffix.lower() not in (".step", ".stp"):
        raise ParameterError(f"write_step writes .step or .stp files, got {target.name!r}")
    if schema not in _SCHEMAS:
        raise ParameterError(f"schema must be one of {sorted(_SCHEMAS)}, got {schema!r}")
    parts = _solids(solid)
    if not parts:
        raise ParameterError("solid holds no part: nothing to write to a STEP file")
    o = _occ.occ()
    app = o.XCAFApp_Application.GetApplication_s()
    doc = o.TDocStd_Document(o.TCollection_ExtendedString("MDTV-XCAF"))
    app.InitDocument(doc)
    tool = o.XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    for name, s in parts.items():
        label = tool.AddShape(s, False)
        o.TDataStd_Name.Set_s(label, o.TCollection_ExtendedString(str(name)))
    o.Interface_Static.SetCVal_s("write.step.schema", _SCHEMAS[schema])
    o.Interface_Static.SetCVal_s("write.step.unit", "MM")
    o.Interface_Static.SetCVal_s("xstep.cascade.unit", "MM")
    writer = o.STEPCAFControl_Writer()
    writer.SetNameMode(True)
    with _occ.quiet():
        ok = writer.Transfer(doc, o.STEPControl_StepModelType.STEPControl_AsIs)
    if not ok:
        raise InputError(f"OpenCascade could not translate the solids to STEP for {target}")
    with atomic_path(target) as tmp, _occ.quiet():
        status = writer.Write(str(tmp))
        if status != o.IFSelect_ReturnStatus.IFSelect_RetDone:
            raise InputError(f"OpenCascade could not write the STEP file {target} (status {status})")
    return target


def read_step(path: str | os.PathLike) -> SolidModel:
    """Read the solids of a STEP file (lengths in mm) as a :class:`SolidModel`.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    SolidModel
        One entry per solid body, named as in the file (``part1``... when
        unnamed); ``control`` is empty.
    """
    src = Path(path)
    if not src.is_file():
        raise InputError(f"STEP file {src} does not exist")
    o = _occ.occ()
    app = o.XCAFApp_Application.GetApplication_s()
    doc = o.TDocStd_Document(o.TCollection_ExtendedString("MDTV-XCAF"))
    app.InitDocument(doc)
    o.Interface_Static.SetCVal_s("xstep.cascade.unit", "MM")
    reader = o.STEPCAFControl_Reader()
    reader.SetNameMode(True)
    with _occ.quiet():
        status = reader.ReadFile(str(src))
        ok = status == o.IFSelect_ReturnStatus.IFSelect_RetDone and reader.Transfer(doc)
    if not ok:
        raise InputError(f"{src} is not a STEP file OpenCascade can read (status {status})")
    tool = o.XCAFDoc_DocumentTool.ShapeTool_s(doc.Main())
    labels = o.Sequence_TDF_Label()
    tool.GetFreeShapes(labels)
    solids: dict = {}
    for i in range(1, labels.Length() + 1):
        label = labels.Value(i)
        shape = tool.GetShape_s(label)
        name_attr = o.TDataStd_Name()
        name = None
        if label.FindAttribute(o.TDataStd_Name.GetID_s(), name_attr):
            name = name_attr.Get().ToExtString()
        found = _occ.solids_of(shape)
        for j, s in enumerate(found):
            key = name if (name and len(found) == 1) else f"{name or 'part'}{len(solids) + 1 if not name else j + 1}"
            while key in solids:
                key = f"{key}_"
            solids[key] = s
    if not solids:
        raise InputError(f"{src} holds no solid body")
    return SolidModel(solids=solids)
