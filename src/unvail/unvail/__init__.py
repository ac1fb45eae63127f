"""UnVAIL's library and command line, one room per concern (docs/architecture.md): ``bags``,
``data``, ``report``, ``system``, ``runs``, ``sweeps``, ``pipeline``; ``commands`` (one per CLI
command) and ``cli`` only parse arguments and call them."""
