"""Optional dependencies of the widgets, failing late with the extra to install."""

from ctkit.errors import MissingDependencyError


def require_ipywidgets():
    try:
        import ipywidgets
    except ImportError:  # pragma: no cover - depends on the environment
        raise MissingDependencyError(
            "the notebook widgets need ipywidgets: pip install 'ctkit-fe[widgets]'"
        ) from None
    return ipywidgets


def require_ipympl():
    """ipympl's canvas backend, imported without changing pyplot's backend.

    Importing ``ipympl`` switches pyplot to its interactive backend when
    matplotlib is already loaded, which would turn every later
    ``plt.show()`` of the notebook into a live canvas instead of an inline
    picture; the backend in use before the import is put back.
    """
    import sys

    mpl = sys.modules.get("matplotlib")
    before = mpl.rcParams._get_backend_or_none() if mpl is not None else None  # noqa: SLF001
    try:
        import ipympl.backend_nbagg
    except ImportError:  # pragma: no cover - depends on the environment
        raise MissingDependencyError(
            "drawing on slices with the mouse needs ipympl: pip install 'ctkit-fe[widgets]'"
        ) from None
    if before is not None:
        import matplotlib

        if matplotlib.rcParams._get_backend_or_none() != before:  # noqa: SLF001
            matplotlib.use(before)
    return ipympl.backend_nbagg
