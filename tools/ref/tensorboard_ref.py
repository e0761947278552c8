"""TensorBoard reference for groco's hand-written event files (crates/groco-core/src/io/tensorboard.rs).

Run by hand (CI never runs Python). Needs the `tensorboard` package and its light deps, e.g.
    pip install --target /tmp/tbpkgs --no-deps tensorboard protobuf absl-py six
    PYTHONPATH=/tmp/tbpkgs .venv/bin/python tools/ref/tensorboard_ref.py write
    PYTHONPATH=/tmp/tbpkgs .venv/bin/python tools/ref/tensorboard_ref.py read <event file>

`write` produces crates/groco-core/tests/fixtures/tensorboard_ref.tfevents with the official protobuf
classes and the official TFRecord writer (tensorboard.summary.writer.record_writer.RecordWriter, whose
masked CRC-32C comes from tensorboard's tensorflow stub); the Rust test encodes the same events and
compares bytes. `read` prints every event of a file (ours or theirs) as TensorBoard decodes it.
"""

import os
import sys

from tensorboard.compat.proto import event_pb2, summary_pb2, tensor_pb2, tensor_shape_pb2
from tensorboard.summary.writer.record_writer import RecordWriter

HERE = os.path.dirname(os.path.abspath(__file__))
FIXTURE = os.path.join(HERE, "..", "..", "crates", "groco-core", "tests", "fixtures", "tensorboard_ref.tfevents")

WALL = 1700000000.25
FAKE_PNG = b"\x89PNG\r\n\x1a\n" + bytes(range(20))


def text_value(tag, text):
    # Same construction as torch.utils.tensorboard.summary.text.
    from tensorboard.plugins.text.plugin_data_pb2 import TextPluginData

    meta = summary_pb2.SummaryMetadata(
        plugin_data=summary_pb2.SummaryMetadata.PluginData(
            plugin_name="text", content=TextPluginData(version=0).SerializeToString()
        )
    )
    tensor = tensor_pb2.TensorProto(
        dtype="DT_STRING",
        string_val=[text.encode("utf_8")],
        tensor_shape=tensor_shape_pb2.TensorShapeProto(dim=[tensor_shape_pb2.TensorShapeProto.Dim(size=1)]),
    )
    return summary_pb2.Summary.Value(tag=tag, metadata=meta, tensor=tensor)


def events():
    V = summary_pb2.Summary.Value
    return [
        event_pb2.Event(wall_time=WALL, file_version="brain.Event:2"),
        event_pb2.Event(wall_time=WALL + 1.0, step=7, summary=summary_pb2.Summary(value=[V(tag="loss", simple_value=0.25)])),
        event_pb2.Event(
            wall_time=WALL + 2.5,
            step=123456789012,
            summary=summary_pb2.Summary(value=[V(tag="train/a", simple_value=-1.5), V(tag="train/b", simple_value=0.0)]),
        ),
        event_pb2.Event(wall_time=WALL + 3.0, step=-2, summary=summary_pb2.Summary(value=[V(tag="neg", simple_value=3.0e-8)])),
        event_pb2.Event(
            wall_time=WALL + 4.0,
            step=300,
            summary=summary_pb2.Summary(
                value=[
                    V(
                        tag="img/rgb",
                        image=summary_pb2.Summary.Image(height=2, width=3, colorspace=3, encoded_image_string=FAKE_PNG),
                    )
                ]
            ),
        ),
        event_pb2.Event(wall_time=WALL + 5.0, step=301, summary=summary_pb2.Summary(value=[text_value("notes", "ratio *1.0* ok")])),
    ]


def write():
    with open(FIXTURE, "wb") as f:
        w = RecordWriter(f)
        for e in events():
            w.write(e.SerializeToString())
        w.flush()
    print(f"wrote {os.path.getsize(FIXTURE)} bytes to {os.path.normpath(FIXTURE)}")


def read(path):
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    for e in EventFileLoader(path).Load():
        kind = e.WhichOneof("what")
        if kind == "file_version":
            print(f"{e.wall_time:.6f} step={e.step} file_version={e.file_version}")
            continue
        for v in e.summary.value:
            # EventFileLoader migrates simple_value to a scalar tensor; print whichever is there.
            if v.HasField("simple_value"):
                print(f"{e.wall_time:.6f} step={e.step} scalar {v.tag} = {v.simple_value!r}")
            elif v.HasField("image"):
                print(f"{e.wall_time:.6f} step={e.step} image {v.tag} {v.image.width}x{v.image.height}x{v.image.colorspace} {len(v.image.encoded_image_string)} bytes")
            elif v.HasField("tensor"):
                t = v.tensor
                if t.float_val:
                    val = list(t.float_val)
                elif v.metadata.plugin_data.plugin_name == "images":  # [width, height, png...]
                    val = [s.decode() for s in t.string_val[:2]] + [f"{len(s)}-byte PNG" for s in t.string_val[2:]]
                elif t.string_val:
                    val = [s.decode("utf_8", "replace") for s in t.string_val]
                else:
                    val = t.tensor_content
                print(f"{e.wall_time:.6f} step={e.step} tensor {v.tag} plugin={v.metadata.plugin_data.plugin_name} {val}")


if __name__ == "__main__":
    if len(sys.argv) >= 2 and sys.argv[1] == "write":
        write()
    elif len(sys.argv) == 3 and sys.argv[1] == "read":
        read(sys.argv[2])
    else:
        sys.exit(__doc__)
