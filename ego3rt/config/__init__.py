"""Configuration: frozen dataclasses, YAML presets under ``ego3rt/configs/``, dotted overrides."""

from ego3rt.config.loader import apply_overrides, from_dict, load_config, preset_names, read_preset, to_dict

__all__ = ["apply_overrides", "from_dict", "load_config", "preset_names", "read_preset", "to_dict", "load_run_config"]


def load_run_config(preset=None, overrides=()):
    """The run :class:`~ego3rt.config.schema.Config` from a preset name or path and ``--set`` overrides.

    Besides each section's own checks, the settings that must agree across sections are checked,
    and ``data.normalization: auto`` is resolved from the backbone weights (:mod:`ego3rt.pretrained`).
    """
    from ego3rt.config.schema import Config
    from ego3rt.errors import UserError

    cfg = load_config(Config, preset, overrides)
    views, cameras = cfg.model.decoder.max_views, len(cfg.data.cameras)
    if cameras > views:
        raise UserError(f"config key 'model.decoder.max_views': expected at least the {cameras} cameras of data.cameras, got {views}")
    from ego3rt.pretrained import resolve_normalization

    return resolve_normalization(cfg)
