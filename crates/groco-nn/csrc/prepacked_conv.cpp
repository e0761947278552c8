// oneDNN convolutions with pre-packed weights and fused post-ops, for CPU inference; and the dlopen
// of libtorch's CUDA backend.
//
// libtorch's `aten::convolution` on a CPU float32 tensor reorders the weight into oneDNN's blocked
// layout on every call; `mkldnn::_convolution_pointwise` (the op PyTorch's inductor emits for frozen
// CPU graphs) takes a weight reordered once (`aten::mkldnn_reorder_conv2d_weight`) and can fuse a
// ReLU, or an add of another tensor followed by a ReLU (ResNet's residual), into the convolution.
// tch binds only native_functions.yaml ops, so this shim calls the registered op by name through the
// dispatcher (boxed: no dependence on the C++ signature types of that op).
//
// Every function catches C++ exceptions and returns nullptr with a malloc'd message in *err.
#include <ATen/ATen.h>
#include <ATen/core/dispatch/Dispatcher.h>
#include <ATen/core/stack.h>

#include <dlfcn.h>

#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

namespace {

char* copy_message(const std::string& s) {
  char* out = static_cast<char*>(std::malloc(s.size() + 1));
  if (out != nullptr) std::memcpy(out, s.c_str(), s.size() + 1);
  return out;
}

std::vector<int64_t> pair(const int64_t* v) { return {v[0], v[1]}; }

const c10::OperatorHandle& pointwise_op() {
  static const c10::OperatorHandle op =
      c10::Dispatcher::singleton().findSchemaOrThrow("mkldnn::_convolution_pointwise", "");
  return op;
}

const c10::OperatorHandle& pointwise_binary_op() {
  static const c10::OperatorHandle op =
      c10::Dispatcher::singleton().findSchemaOrThrow("mkldnn::_convolution_pointwise", "binary");
  return op;
}

}  // namespace

extern "C" {

// 1 when libtorch was built with oneDNN and registers mkldnn::_convolution_pointwise(.binary).
int groco_prepacked_conv_available() {
  try {
    if (!at::hasMKLDNN()) return 0;
    auto& d = c10::Dispatcher::singleton();
    return d.findSchema({"mkldnn::_convolution_pointwise", ""}).has_value() &&
                   d.findSchema({"mkldnn::_convolution_pointwise", "binary"}).has_value()
               ? 1
               : 0;
  } catch (...) {
    return 0;
  }
}

// dlopen(path, RTLD_NOW | RTLD_GLOBAL): loads libtorch_cuda.so, whose static initialisers register
// libtorch's CUDA backend (see src/cuda.rs). 1 on success, else 0 and dlerror() in *err.
int groco_dlopen_global(const char* path, char** err) {
  if (dlopen(path, RTLD_NOW | RTLD_GLOBAL) != nullptr) return 1;
  const char* e = dlerror();
  *err = copy_message(e != nullptr ? e : "dlopen failed");
  return 0;
}

// 1 while autograd records (outside no_grad / inference mode).
int groco_grad_mode_enabled() { return at::GradMode::is_enabled() ? 1 : 0; }

void groco_prepacked_conv_free_message(char* msg) { std::free(msg); }

// The weight (O x I/groups x kH x kW, CPU float32, any strides) reordered into the oneDNN layout
// that the convolution of an input of size input_size[4] prefers (an opaque MkldnnCPU tensor).
at::Tensor* groco_prepack_conv_weight(const at::Tensor* weight, const int64_t* padding, const int64_t* stride,
                                      const int64_t* dilation, int64_t groups, const int64_t* input_size,
                                      char** err) {
  try {
    at::NoGradGuard no_grad;
    at::Tensor w = weight->contiguous().to_mkldnn();
    std::vector<int64_t> size(input_size, input_size + 4);
    at::Tensor packed = at::mkldnn_reorder_conv2d_weight(w, pair(padding), pair(stride), pair(dilation), groups,
                                                         c10::IntArrayRef(size));
    return new at::Tensor(std::move(packed));
  } catch (const std::exception& e) {
    *err = copy_message(e.what());
  } catch (...) {
    *err = copy_message("unknown C++ exception");
  }
  return nullptr;
}

// conv(x, packed) + bias, then `unary` ("none" or "relu"); channels-last output for a channels-last x.
// With `other` (same shape as the output): conv + bias + other, then `unary` ("none" or "relu").
at::Tensor* groco_prepacked_conv(const at::Tensor* x, const at::Tensor* packed, const at::Tensor* bias,
                                 const at::Tensor* other, const int64_t* padding, const int64_t* stride,
                                 const int64_t* dilation, int64_t groups, const char* unary, char** err) {
  try {
    at::NoGradGuard no_grad;
    std::optional<at::Tensor> b;
    if (bias != nullptr) b = *bias;
    torch::jit::Stack stack;
    stack.reserve(13);
    stack.emplace_back(*x);
    if (other != nullptr) stack.emplace_back(*other);
    stack.emplace_back(*packed);
    stack.emplace_back(b);
    stack.emplace_back(pair(padding));
    stack.emplace_back(pair(stride));
    stack.emplace_back(pair(dilation));
    stack.emplace_back(groups);
    if (other != nullptr) {
      // binary_attr, alpha, unary_attr, unary_scalars, unary_algorithm
      stack.emplace_back(std::string("add"));
      stack.emplace_back(c10::IValue(c10::Scalar(1.0)));
      // After a binary post-op oneDNN takes no unary attr (None) or "relu"; "none" is refused.
      if (std::strcmp(unary, "none") == 0) {
        stack.emplace_back(c10::IValue());
      } else {
        stack.emplace_back(std::string(unary));
      }
      stack.emplace_back(c10::List<std::optional<c10::Scalar>>());
      stack.emplace_back(c10::IValue());
      pointwise_binary_op().callBoxed(&stack);
    } else {
      // attr, scalars, algorithm
      stack.emplace_back(std::string(unary));
      stack.emplace_back(c10::List<std::optional<c10::Scalar>>());
      stack.emplace_back(c10::IValue());
      pointwise_op().callBoxed(&stack);
    }
    if (stack.size() != 1 || !stack[0].isTensor()) {
      *err = copy_message("mkldnn::_convolution_pointwise returned no tensor");
      return nullptr;
    }
    return new at::Tensor(stack[0].toTensor());
  } catch (const std::exception& e) {
    *err = copy_message(e.what());
  } catch (...) {
    *err = copy_message("unknown C++ exception");
  }
  return nullptr;
}

}  // extern "C"
