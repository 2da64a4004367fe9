"""The helical FBG sensor: fiber layout, strain model, calibration, noise, wavelengths, sensor."""
