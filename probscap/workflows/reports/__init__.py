"""Result folders, uncertainty maps and pictures."""
