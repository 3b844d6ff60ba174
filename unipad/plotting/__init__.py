"""Pictures of results (numpy / matplotlib / cv2 drawing only: no torch modules, no Lightning).

``render_panels``: depth / RGB panel rows of a rendered camera view (pre-training); ``detection``: the BEV
picture of a detection frame; ``segmentation``: the BEV picture of a segmented frame. Callers: the picture
callbacks (``callbacks/pictures.py``, ``callbacks/render_maps.py``), ``predict.py`` and, through those
callbacks, ``eval.py``.
"""
