"""JPEG variants that a strict decoder must accept (datasets/src/codec.rs decodes JPEG frames in strict mode, so
a truncated or garbled frame is an error; these check that valid files of the kinds cameras and tools write are
not refused). Run once; the files are committed beside this script:

    python3 -m venv venv && venv/bin/pip install pillow==13.0.0
    venv/bin/python make_jpegs.py
"""

from PIL import Image

W, H = 48, 32
img = Image.new("RGB", (W, H))
img.putdata([((x * 5) % 256, (y * 8) % 256, ((x + y) * 3) % 256) for y in range(H) for x in range(W)])

img.save("baseline_420.jpg", quality=90)
img.save("baseline_444.jpg", quality=90, subsampling=0)
img.save("progressive.jpg", quality=85, progressive=True)
img.save("optimized_huffman.jpg", quality=85, optimize=True)
img.save("restart_markers.jpg", quality=85, restart_marker_blocks=2)
img.convert("L").save("grayscale.jpg", quality=90)
img.convert("CMYK").save("cmyk.jpg", quality=90)
