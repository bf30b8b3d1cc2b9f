"""The page of `tbuffer view` (index.html), shipped as package data."""
