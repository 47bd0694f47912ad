"""ego3rt.model"""
