"""Controllers the controller manager runs, one module each."""
