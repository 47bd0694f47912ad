"""ego3rt.synth"""
