"""The automatic-caption stage (the paper's WMC): rendered frames -> captions -> MM-Dist filter -> dataset.

* ``blender_addon.render``: motions to PNG frames (Workbench; ``render_cmd`` runs it as ``mdd render``);
* :mod:`model`: BLIP-2-style captioner (per-frame ViT + temporal embedding + Q-Former + causal LM);
* :mod:`data`: frames on disk and (clip, caption) pairs;
* :mod:`train`: ``mdd caption-train`` on the shared loop;
* :mod:`generate`: ``mdd caption`` (nucleus sampling, several captions per clip, TSV);
* :mod:`filter`: ``mdd caption-filter`` (MM-Dist through the evaluator; an automatic-caption dataset);
* :mod:`wmc`: ``mdd wmc`` (render -> caption -> filter in one command).

Heavy imports (torch, transformers, bpy) happen in the submodules that need them.
"""
