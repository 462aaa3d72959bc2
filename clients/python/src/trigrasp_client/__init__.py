"""Python client for trigrasp, the triangle grasp service (standard library only).

>>> from trigrasp_client import Client
>>> client = Client("http://127.0.0.1:8080")
>>> detection = client.grasps("frame.png", top_k=3)      # doctest: +SKIP
>>> [(g.x, g.y, g.theta_deg) for g in detection.grasps]  # doctest: +SKIP
"""

from ._client import Client
from ._errors import TrigraspError, TrigraspUnavailable
from ._models import Detection, Frame, Grasp, ImageSize, Pose, Spatial, SpatialFlags, Timings
from ._png import encode_png, png_size

__version__ = "0.1.0"

__all__ = [
    "Client",
    "Detection",
    "Frame",
    "Grasp",
    "ImageSize",
    "Pose",
    "Spatial",
    "SpatialFlags",
    "Timings",
    "TrigraspError",
    "TrigraspUnavailable",
    "encode_png",
    "png_size",
    "__version__",
]
