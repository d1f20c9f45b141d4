"""Data files shipped inside the package (trained model weights and their model cards),
read with :mod:`importlib.resources` so that they are found in any installation."""
