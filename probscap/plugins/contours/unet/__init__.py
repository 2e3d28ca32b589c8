"""The U-Net contour detector: architecture (:mod:`.model`), data (:mod:`.data`), training
(:mod:`.train`), evaluation (:mod:`.evaluate`) and the ``unet`` plugin (:mod:`.plugin`).

Nothing here imports torch until a network is built or loaded.
"""
