"""The studio: draw a track, drive it by keyboard, replay the run through the node and look at the result,
in one local web page (`python -m harness studio`; docs/studio.md)."""
