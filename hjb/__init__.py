"""hjb package."""
