"""DRR renderers (the probscap.renderers group): numpy, opencl and mesh."""
