"""CorrView desktop viewer (PySide6 + pyvista). Importing the package loads nothing heavy; the Qt window
lives in ``app.main_window``, the model in ``app.state``, the off-screen renderer in ``app.rendering``."""
