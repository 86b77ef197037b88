"""The synthetic LEBL→LEMD data world: weather, METAR, traffic and surveillance in the real landing formats.

``python -m pipeline.synth --help`` for the command line; ``generate_world(out_root, WorldSpec(...))`` from code.
"""

from pipeline.synth.spec import WorldSpec
from pipeline.synth.world import generate_world

__all__ = ["WorldSpec", "generate_world"]
