"""Network components: embeddings, conditioning blocks, masks, encoders and backbones.

Every module in this package is imported by ``udit.registry.discover()``, so components defined
here register themselves.
"""
