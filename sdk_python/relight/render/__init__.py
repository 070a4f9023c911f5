"""relight.render: the run-time renderer of Relight Bundles (torch; CPU and CUDA, one code path).

    from relight.render import Renderer
    r = Renderer("room.usdz", device="cpu")      # loads G-buffers, pages, pools once
    img = r.render("look.json", mode="delta")     # float32 [H, W, 3]
    img2 = r.render(other_look)                   # reuses everything loaded and cached

Modules: ``renderer`` (the API, per-surface work and its cache, composite modes), ``shading``
(the per-pair kernel and the rest of the shading math as torch functions), ``analytic`` (the
analytic estimator of spec/analytic.md: polygon integrals, LTC, ratio estimator), ``prefilter``
(mip pyramids, footprints, Toksvig, shading cells), ``scene`` (loading a
bundle into device tensors), ``reference`` (the slow, obvious float64 implementation of
spec/shading.md the fast path is tested against), ``metrics`` (PSNR, relative MSE, FLIP),
``bench`` + ``benchscene`` (``relight bench``), ``cli`` (``relight render``, ``relight bench``).
"""

from relight.threads import prefer_passive_wait

# Before torch loads GNU OpenMP: its pool threads wait passively unless the user chose otherwise
# (spinning waits make renders 20-100x slower on a busy CPU; see relight.threads).
prefer_passive_wait()

from .renderer import SUPPORTED_FEATURES, Renderer, RenderStats  # noqa: E402
from .shading import combine_weights, pair_sums  # noqa: E402

__all__ = ["Renderer", "RenderStats", "SUPPORTED_FEATURES", "pair_sums", "combine_weights"]
