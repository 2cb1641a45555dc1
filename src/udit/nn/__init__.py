"""Network components: embeddings, conditioning blocks, masks, encoders and backbones.

Pure ``torch.nn`` modules that import only udit's ground modules. The modules that register
components are listed in the ``udit.components`` entry-point group of ``pyproject.toml``.
"""
