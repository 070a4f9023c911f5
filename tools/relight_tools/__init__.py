"""relight_tools: converters that make Relight Bundles from Mitsuba 3 scenes and renderer passes.

Commands (wired into ``relight`` by :func:`relight_tools.cli.add_commands`): ``bake`` (Mitsuba scene →
bundle), ``import-aovs`` (a DCC's EXR passes + shadow masks → bundle), ``maps`` (procedural height and
normal maps), ``reference`` (ground truth with the spec's shading model) and ``compare`` (PSNR, relative
MSE, FLIP). Mitsuba is imported lazily through :func:`relight_tools.mitsuba_env.mitsuba`.
"""

__all__ = ["__version__"]

__version__ = "0.1.0"
