"""The policy server (``udit serve``) and its robot-side client.

:mod:`udit.serve.client` imports no torch; import :mod:`udit.serve.server` for the server.
"""
