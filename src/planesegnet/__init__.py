"""PlaneSegNet: fast piece-wise plane instance segmentation from one RGB image, and an NDT-RANSAC RGB-D labeller."""
from .structures import Planes

__version__ = "0.1.0"
__all__ = ["PlaneSegNet", "Planes", "__version__"]


def __getattr__(name):
    # the network pulls in torch modules and the backbones: import it only when asked for
    if name == "PlaneSegNet":
        from .api import PlaneSegNet

        return PlaneSegNet
    raise AttributeError(name)
