"""Map files and their names: EXR and 16-bit PNG files (files, exr_writer), output path templates
(paths), the fingerprints that --skip-existing compares (fingerprint)."""
