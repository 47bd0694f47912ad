"""Configuration: frozen dataclasses, YAML presets under ``ego3rt/configs/``, dotted overrides."""

from ego3rt.config.loader import apply_overrides, from_dict, load_config, preset_names, read_preset, to_dict

__all__ = ["apply_overrides", "from_dict", "load_config", "preset_names", "read_preset", "to_dict", "load_run_config"]


def load_run_config(preset=None, overrides=()):
    """The run :class:`~ego3rt.config.schema.Config` from a preset name or path and ``--set`` overrides."""
    from ego3rt.config.schema import Config

    return load_config(Config, preset, overrides)
