// `torch.save`-format files (the zip archive of `data.pkl` + one record per tensor storage) from
// Rust, written and read by libtorch's own serializer (src/pth.rs): a dict of named tensors, ints
// and bools such as monodepth2's `encoder.pth`.
//
// Written as `torch::pickle_save` does (libtorch's Pickler, then writeArchiveAndTensors into a
// PyTorchStreamWriter), with two differences: the Pickler does not tag the dict with
// `torch.jit._pickle.restore_type_tag` (a global that `torch.load(weights_only=True)`, PyTorch's
// default since 2.6, refuses), and a `byteorder` record is written as Python's `torch.save` does.
// Read back with `torch::pickle_load`.
//
// Also traced TorchScript modules (groco_trace_*): libtorch's tracer as tch's
// CModule::create_by_tracing drives it, except that several outputs are returned as one tuple (a
// TorchScript method has a single return value; tch registers each output separately, which
// libtorch then refuses to save).
//
// Every function catches C++ exceptions and returns 0 (or null) with a malloc'd message in *err.
#include <ATen/ATen.h>
#include <caffe2/serialize/in_memory_adapter.h>
#include <caffe2/serialize/inline_container.h>
#include <torch/csrc/jit/api/module.h>
#include <torch/csrc/jit/frontend/tracer.h>
#include <torch/csrc/jit/passes/fixup_trace_scope_blocks.h>
#include <torch/csrc/jit/passes/normalize_ops.h>
#include <torch/csrc/jit/serialization/export.h>
#include <torch/csrc/jit/serialization/pickle.h>
#include <torch/csrc/jit/serialization/pickler.h>

#include <cstdlib>
#include <cstring>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

namespace {

char* pth_copy_message(const std::string& s) {
  char* out = static_cast<char*>(std::malloc(s.size() + 1));
  if (out != nullptr) std::memcpy(out, s.c_str(), s.size() + 1);
  return out;
}

// The trace records the device of every tensor it creates or converts (`aten::to` with a dtype,
// `aten::arange`, `aten::zeros`) as a constant: the trace's device, the CPU. Those constants are
// replaced by the device of the method's first input (`prim::device(input)`), so that the module
// runs where its inputs are (its weights, graph constants, go where `torch.jit.load`'s
// map_location puts them).
void follow_first_input_device(torch::jit::Graph& graph) {
  if (graph.inputs().size() < 2) return;  // self only
  std::vector<torch::jit::Node*> constants;
  for (torch::jit::Node* node : graph.nodes()) {
    if (node->kind() == c10::prim::Constant && node->outputs().size() == 1 &&
        node->output()->type()->kind() == c10::TypeKind::DeviceObjType) {
      constants.push_back(node);
    }
  }
  if (constants.empty()) return;
  torch::jit::Node* device = graph.create(c10::prim::device, {graph.inputs()[1]});
  device->output()->setType(c10::DeviceObjType::get());
  graph.prependNode(device);
  for (torch::jit::Node* c : constants) {
    c->output()->replaceAllUsesWith(device->output());
    c->destroy();
  }
}

// Whether the object of a torch.save archive is a collections.OrderedDict (a Python
// `state_dict()`): its pickle (protocol 2, as torch.save writes) then starts with that global.
// libtorch's unpickler reads such a dict as None (it expects OrderedDicts only as a tensor's
// empty backward hooks), so the load fails with an internal assert; this names the cause instead.
bool top_level_is_ordered_dict(const char* data, size_t len) {
  try {
    caffe2::serialize::PyTorchStreamReader reader(std::make_unique<caffe2::serialize::MemoryReadAdapter>(data, len));
    auto [bytes, size] = reader.getRecord("data.pkl");
    static const char kGlobal[] = "\x80\x02" "ccollections\nOrderedDict\n";
    const size_t n = sizeof(kGlobal) - 1;
    return size >= n && std::memcmp(bytes.get(), kGlobal, n) == 0;
  } catch (...) {
    return false;
  }
}

}  // namespace

extern "C" {

// Value kinds of an entry (src/pth.rs `PthValue`).
enum { GROCO_PTH_TENSOR = 0, GROCO_PTH_INT = 1, GROCO_PTH_BOOL = 2 };

void groco_pth_free(void* p) { std::free(p); }

// The bytes of a torch.save file holding the dict {keys[i]: value i} in this order: value i is
// *tensors[i] (kind 0), ints[i] (kind 1) or ints[i] != 0 (kind 2). On success 1, *out (malloc'd,
// free with groco_pth_free) and *out_len.
int groco_pth_save(const char* const* keys, const int* kinds, const at::Tensor* const* tensors, const int64_t* ints,
                   int64_t n, char** out, size_t* out_len, char** err) {
  try {
    c10::impl::GenericDict dict(c10::StringType::get(), c10::AnyType::get());
    for (int64_t i = 0; i < n; ++i) {
      std::string key(keys[i]);
      if (dict.contains(key)) throw std::invalid_argument("duplicate key " + key);
      switch (kinds[i]) {
        case GROCO_PTH_TENSOR:
          dict.insert(key, *tensors[i]);
          break;
        case GROCO_PTH_INT:
          dict.insert(key, ints[i]);
          break;
        case GROCO_PTH_BOOL:
          dict.insert(key, ints[i] != 0);
          break;
        default:
          throw std::invalid_argument("unknown value kind for key " + key);
      }
    }
    std::vector<char> pickle_data;
    torch::jit::Pickler pickler(
        [&](const char* buf, size_t size) { pickle_data.insert(pickle_data.end(), buf, buf + size); },
        /*tensor_table=*/nullptr, /*type_renamer=*/nullptr, /*memoized_class_types=*/nullptr,
        /*get_tensor_id=*/nullptr, /*tag_aggregates=*/false);
    pickler.protocol();
    pickler.pushIValue(dict);
    pickler.stop();

    std::vector<char> archive;
    {
      caffe2::serialize::PyTorchStreamWriter writer([&](const void* data, size_t len) {
        const char* p = static_cast<const char*>(data);
        archive.insert(archive.end(), p, p + len);
        return len;
      });
      torch::jit::writeArchiveAndTensors("data", pickle_data.data(), pickle_data.size(), pickler.tensorData(),
                                         writer);
      static const char kLittle[] = "little";
      writer.writeRecord("byteorder", kLittle, sizeof(kLittle) - 1);
      writer.writeEndOfFile();
    }
    char* buf = static_cast<char*>(std::malloc(archive.empty() ? 1 : archive.size()));
    if (buf == nullptr) throw std::bad_alloc();
    std::memcpy(buf, archive.data(), archive.size());
    *out = buf;
    *out_len = archive.size();
    return 1;
  } catch (const std::exception& e) {
    *err = pth_copy_message(e.what());
  } catch (...) {
    *err = pth_copy_message("unknown C++ exception");
  }
  return 0;
}

// Reads a torch.save file's bytes whose object is a dict with string keys; calls
// entry(ctx, key, kind, tensor, int) per entry in order: kind 0 with a new heap at::Tensor* the
// callee owns, 1 an int, 2 a bool (as 0/1), 3 any other value (its type name in key's place is
// not given: the callee reports the key). Returns 1, or 0 with *err.
int groco_pth_load(const char* data, size_t len, void* ctx,
                   void (*entry)(void*, const char*, int, at::Tensor*, int64_t), char** err) {
  try {
    std::vector<char> bytes(data, data + len);
    c10::IValue v = torch::jit::pickle_load(bytes);
    if (!v.isGenericDict()) throw std::invalid_argument("the file's object is a " + v.tagKind() + ", not a dict");
    for (const auto& e : v.toGenericDict()) {
      if (!e.key().isString()) throw std::invalid_argument("a dict key is a " + e.key().tagKind() + ", not a string");
      const std::string& key = e.key().toStringRef();
      const c10::IValue& val = e.value();
      if (val.isTensor()) {
        entry(ctx, key.c_str(), GROCO_PTH_TENSOR, new at::Tensor(val.toTensor()), 0);
      } else if (val.isBool()) {
        entry(ctx, key.c_str(), GROCO_PTH_BOOL, nullptr, val.toBool() ? 1 : 0);
      } else if (val.isInt()) {
        entry(ctx, key.c_str(), GROCO_PTH_INT, nullptr, val.toInt());
      } else {
        entry(ctx, key.c_str(), 3, nullptr, 0);
      }
    }
    return 1;
  } catch (const std::exception& e) {
    *err = pth_copy_message(top_level_is_ordered_dict(data, len)
                                ? "the file holds a collections.OrderedDict (a Python state_dict()), which "
                                  "libtorch's unpickler cannot read: save a plain dict instead "
                                  "(torch.save(dict(sd), path))"
                                : e.what());
  } catch (...) {
    *err = pth_copy_message("unknown C++ exception");
  }
  return 0;
}

// Starts tracing: a new module `name` whose method will take `inputs` (in this order, named
// names[i] in its schema) after `self`. Returns the module (free with groco_trace_free), or null with *err. Every ATen op run on
// these inputs until groco_trace_end is recorded.
void* groco_trace_begin(const char* name, const at::Tensor* const* inputs, const char* const* names, int64_t n,
                        char** err) {
  try {
    if (torch::jit::tracer::isTracing()) throw std::invalid_argument("a trace is already in progress");
    auto module = std::make_unique<torch::jit::Module>(name);
    // The attribute every scripted module has (`m.training`, `m.eval()` in Python), false.
    module->register_attribute("training", c10::BoolType::get(), false);
    auto state = std::make_shared<torch::jit::tracer::TracingState>();
    torch::jit::tracer::setTracingState(state);
    state->graph->insertInput(0, "self")->setType(module->_ivalue()->type());
    for (int64_t i = 0; i < n; ++i) {
      auto* value = state->graph->addInput(names[i]);
      value->setType(torch::jit::TensorType::get());
      state->setValue(*inputs[i], value);
    }
    return module.release();
  } catch (const std::exception& e) {
    *err = pth_copy_message(e.what());
  } catch (...) {
    *err = pth_copy_message("unknown C++ exception");
  }
  torch::jit::tracer::abandon();
  return nullptr;
}

// Ends the trace begun with groco_trace_begin: the method `fn_name` of `module` returns
// outputs[0] (n == 1) or the tuple of the n outputs. Returns 1, or 0 with *err (the trace is then
// abandoned).
int groco_trace_end(void* module, const char* fn_name, const at::Tensor* const* outputs, int64_t n, char** err) {
  try {
    auto* m = static_cast<torch::jit::Module*>(module);
    const auto& state = torch::jit::tracer::getTracingState();
    if (state == nullptr) throw std::invalid_argument("no trace in progress");
    if (n < 1) throw std::invalid_argument("a traced method needs at least one output");
    std::vector<c10::IValue> outs;
    for (int64_t i = 0; i < n; ++i) outs.emplace_back(*outputs[i]);
    c10::IValue out = n == 1 ? outs[0] : c10::IValue(c10::ivalue::Tuple::create(std::move(outs)));
    state->graph->registerOutput(state->getOutput(out, 0));
    std::shared_ptr<torch::jit::Graph> graph = state->graph;
    torch::jit::FixupTraceScopeBlocks(graph, m);
    torch::jit::NormalizeOps(graph);
    torch::jit::tracer::setTracingState(nullptr);
    follow_first_input_device(*graph);
    auto* fn = m->_ivalue()->compilation_unit()->create_function(fn_name, graph);
    m->type()->addMethod(fn);
    return 1;
  } catch (const std::exception& e) {
    *err = pth_copy_message(e.what());
  } catch (...) {
    *err = pth_copy_message("unknown C++ exception");
  }
  torch::jit::tracer::abandon();
  return 0;
}

// Abandons a trace in progress (if any).
void groco_trace_abandon() { torch::jit::tracer::abandon(); }

// The module in eval mode, serialized as torch.jit.save writes it. Returns 1 with *out (malloc'd,
// free with groco_pth_free) and *out_len, or 0 with *err.
int groco_trace_save(void* module, char** out, size_t* out_len, char** err) {
  try {
    auto* m = static_cast<torch::jit::Module*>(module);
    m->eval();
    std::ostringstream os;
    m->save(os);
    const std::string bytes = os.str();
    char* buf = static_cast<char*>(std::malloc(bytes.empty() ? 1 : bytes.size()));
    if (buf == nullptr) throw std::bad_alloc();
    std::memcpy(buf, bytes.data(), bytes.size());
    *out = buf;
    *out_len = bytes.size();
    return 1;
  } catch (const std::exception& e) {
    *err = pth_copy_message(e.what());
  } catch (...) {
    *err = pth_copy_message("unknown C++ exception");
  }
  return 0;
}

void groco_trace_free(void* module) { delete static_cast<torch::jit::Module*>(module); }

}  // extern "C"
