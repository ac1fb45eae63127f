"""Data: bags -> behavioural-cloning samples (``convert``) and their labels (``labels``)."""
