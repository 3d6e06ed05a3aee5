"""Datasets: the HumanML3D layout, corpus builders and captions."""
