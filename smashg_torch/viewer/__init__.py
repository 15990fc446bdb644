"""Viewer: real and synthesised gestures as animated 3-D hands in the browser.

In: folders holding datasets (the dataset format, ``rollout``, ``sequence`` and ``demo``
outputs) and the trained models beside them. Out: a local web page (``python -m
smashg_torch.view``): each clip's fitted hand mesh and skeleton, two clips on one clock, and the
clip's path over its gesture's vector field in the PCA plane. three.js is bundled in
``static/vendor/`` at build time (``tools/viewer/build.sh``); the page fetches nothing else.
"""
from .catalog import Catalog, Entry, build_catalog
from .payload import Meshes, decode_mesh, frame_bytes
from .server import ViewerServer, ViewerThread

__all__ = ["Catalog", "Entry", "Meshes", "ViewerServer", "ViewerThread", "build_catalog", "decode_mesh", "frame_bytes"]
