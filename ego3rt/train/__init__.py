"""ego3rt.train"""
