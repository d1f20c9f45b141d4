"""Training of woolview's learned parts from marker ground truth (needs the ``train``
extra: ``pip install "woolview[train]"`` brings PyTorch).

:mod:`woolview.training.dense` builds the dense-match classifier's training set
(thesis 4.7.1) and trains it; :mod:`woolview.training.mlp` is the torch module.
"""
