"""Built-in trackers (OpenCV only), registered through entry points like any plugin."""
