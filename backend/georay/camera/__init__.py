"""Camera geometry: the RPC model and its readers, map projections and vertical datums, views, the gauge.

Pure math (arrays in, arrays out) except the readers and :class:`georay.camera.views.View`, which
open files.
"""
