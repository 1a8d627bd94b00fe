"""The scenarios and models shipped with layers (installed as the package ``layers.scenarios``)."""
