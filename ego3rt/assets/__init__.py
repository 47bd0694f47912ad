"""Data files shipped with ego3rt (the real nuScenes n008 sensor calibration)."""
