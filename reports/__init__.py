"""Report rendering: HTML, Markdown, JSON and the firmware C header."""
