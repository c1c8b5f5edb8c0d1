"""Bundled world files (``*.geojson``) and the script that generates them.

Load them with :func:`sitl_stub.world.load_world` by name (``"default"``,
``"convex"``, ``"concave"``, ``"thin"``); regenerate them with
``python -m sitl_stub.worlds.generate``.
"""
