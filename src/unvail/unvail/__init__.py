"""UnVAIL's library and command line, one room per concern (docs/architecture.md): ``bags``,
``data``, ``experiments``, ``system``, ``report``; ``commands`` (one per CLI command) and
``cli`` only parse arguments and call them."""
