"""Lab raw data as the data acquisition writes it (CSV/TSV text, .npy/.npz, HDF5) into a raw-data bag.

:mod:`.textsource` and :mod:`.arraysource` read the files in chunks, :mod:`.importer` runs the
checks of :mod:`space_stable_ins.core.rawchecks` and writes the bag (``ssins raw import``).
"""
