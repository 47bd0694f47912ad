"""ego3rt.eval"""
