"""The browser app (`tsdob serve`): viser only. Turns clicks into commands, snapshots into pixels.

- `app.server.app.App` builds the scene, the GUI and the plots on a `viser.ViserServer`
  and runs a publisher thread that pushes the runner's latest snapshot at PUBLISH_HZ.
- `app.server.main.main(argv)` is the command line.
"""
