"""ego3rt.data"""
