"""ego3rt.viz"""
