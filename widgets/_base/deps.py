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


def require_anywidget():
    """anywidget, the base of the slice viewer's browser canvas."""
    try:
        import anywidget
    except ImportError:  # pragma: no cover - depends on the environment
        raise MissingDependencyError(
            "the slice views need anywidget: pip install 'ctkit-fe[widgets]'"
        ) from None
    return anywidget
