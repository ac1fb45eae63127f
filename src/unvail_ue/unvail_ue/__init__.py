"""UnVAIL node package."""
