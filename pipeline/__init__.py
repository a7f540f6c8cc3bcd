"""The engine: stage declarations, content-hash keys, the artifact store, executors and the CLI.

Import cost matters here: deciding that nothing needs to run imports only the standard library.
"""
from pipeline.stage import Stage

__all__ = ["Stage"]
