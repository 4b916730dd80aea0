"""Campaign reports: one self-contained HTML file of figures and tables per report.

Light on purpose: `labd.report.config` is read at start-up by every command, so matplotlib is
only imported by the modules that draw (`labd.report.writer` and below).
"""
