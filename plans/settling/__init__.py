"""Active settling (issue 17): estimate the liquid's modal state from the measured η
(`observer`), then plan a short move that damps it (`damping`)."""
