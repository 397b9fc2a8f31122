"""Procedural synthetic indoor RGB-D frames with exact plane instance ground truth (``planeseg synth``).

    from planesegnet.synth import render_scene, generate_dataset
    frame = render_scene(seed=0, width=320, height=240)      # SynthFrame: rgb, depth, labels, planes, ...
    generate_dataset("synth/", count=100, seed=0, width=320, height=240, workers=2)
"""
from .render import SynthFrame, default_min_instance_pixels, render_scene

__all__ = ["SynthFrame", "render_scene", "generate_dataset", "frame_seed", "default_min_instance_pixels"]


def __getattr__(name):
    # the dataset writer pulls in pycocotools and multiprocessing; load it on first use
    if name in ("generate_dataset", "frame_seed"):
        from . import generate

        return getattr(generate, name)
    raise AttributeError(name)
