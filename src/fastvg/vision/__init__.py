"""Pixels: frame sources, image decoding and encoders. Nothing above this package sees pixels."""
