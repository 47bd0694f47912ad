"""ego3rt.postprocess: from raw head outputs to boxes, shared by training, evaluation, pictures and inference.

    box_coder   CenterPoint box coding (a box <-> its centre cell and a 10-number code)
    decode      top-k, score threshold, per-class circle NMS -> :class:`Detections` per sample
    attributes  nuScenes attributes from class and speed, or from an attribute head
"""

from ego3rt.postprocess.decode import Detections, circle_nms, decode_detections

__all__ = ["Detections", "circle_nms", "decode_detections"]
