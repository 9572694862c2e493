"""CorrView desktop viewer (PySide6 + pyvista). Importing the package loads nothing heavy.

The model is ``app.state`` (no widgets); the window, ``app.main_window``, wires together the views and their camera
link (``app.views``), the match options dock (``app.options_dock``), the picks panel (``app.picks_panel``), the
landmarks panel with Rematch and the map history (``app.landmarks_panel``, over the model ``app.landmarks``), the
recent files (``app.recent_files``), the background jobs (``app.jobs`` over ``app.worker``; the
matches in a child process, ``app.match_process``) and the file and export
dialogs (``app.dialogs``). ``app.rendering`` draws off screen; ``app.cli`` holds the ``view`` and ``render``
commands."""
