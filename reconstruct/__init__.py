"""Event slicing by frame timestamps and the HDF5 training dataset."""
