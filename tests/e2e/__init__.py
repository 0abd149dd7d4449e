"""End-to-end check of the clinician dashboard in headless Chromium (scripts/dashboard-e2e)."""
