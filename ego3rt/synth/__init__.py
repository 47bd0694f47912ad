"""The synthetic world: a procedural town ray-cast into a camera rig and a lidar, written in the
exact nuScenes on-disk format (``ego3rt synth``).

    from ego3rt.synth import generate
    from ego3rt.synth.config import load_synth_config
    world = generate(Path("/tmp/world"), load_synth_config("tiny"))
    # NuScenes(world.version, str(world.dataroot)); splits in world.splits
"""

from ego3rt.synth.config import SynthConfig, load_synth_config
from ego3rt.synth.generate import World, generate, render_sample_camera
from ego3rt.synth.world import SynthWorld

__all__ = ["SynthConfig", "SynthWorld", "World", "generate", "load_synth_config", "render_sample_camera"]
