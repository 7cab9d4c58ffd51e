"""SatGauge-synth: synthetic satellite tiles with ground truth, made the way a vendor makes a product.

A truth scene (terrain, quarries, buildings, trees, roads, water) on a UTM grid is imaged by
rigorous pushbroom sensors (:mod:`georay.synth.sensor`), rendered by casting each pixel's line of
sight through the DSM (:mod:`georay.synth.render`), and delivered with third-order RPCs fitted to
the rigorous model (:mod:`georay.synth.rpcfit`) that carry a pointing bias and a datum offset.
Tiers L1/L2/L3 are described in :mod:`georay.synth.tiers`. Seeds below its ``HELD_OUT_SEED`` are for
training and tuning; it and above are held out for evaluation.
"""

from georay.synth.scene import load_scene, make_scene, scene_cameras, scene_unbiased_rpcs
from georay.synth.tiers import HELD_OUT_SEED, TIERS

__all__ = ["make_scene", "load_scene", "scene_cameras", "scene_unbiased_rpcs", "TIERS", "HELD_OUT_SEED"]
