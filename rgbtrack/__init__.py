"""rgbtrack: RGB-only 6D object pose estimation and tracking, with its own data and training pipeline."""

# pyrender and MuJoCo read their GL platform when first imported: choose headless EGL before any module
# of the package can import them (a user's explicit setting wins).
import rgbtrack.render.egl  # noqa: F401

__version__ = "0.1.0"


def __getattr__(name: str):
    # The public tracker (``rgbtrack.Tracker``), imported on first use: python -m rgbtrack.gen_data needs
    # no networks.
    if name in ("Tracker", "TrackResult"):
        from rgbtrack.infer import session

        return getattr(session, name)
    raise AttributeError(f"module 'rgbtrack' has no attribute {name!r}")
