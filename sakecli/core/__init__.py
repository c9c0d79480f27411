"""Pure numerical functions of SAKE: arrays in, arrays out, no files, no printing."""
