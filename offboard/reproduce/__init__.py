"""`quadstation reproduce`: the thesis's simulation studies, each table beside the printed values."""
