// The gloo names that libtorch's <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp> mentions, declared
// so that header compiles: PyPI's torch wheel ships c10d's headers but not gloo's.
//
// The c10d shim (../../c10d.cpp) only calls ProcessGroupGloo's exported constructor, its static
// Options::create_default / device factories and Backend's virtual collectives; every gloo type here
// is used in that header by pointer only (shared_ptr / unique_ptr members), except
// rendezvous::Store, the base of the header's inline GlooStore, which the shim never instantiates,
// and Context::setTimeout, named by an inline member the shim never calls.
// So nothing of gloo's layout is assumed, and no gloo code is written or called from here.
#pragma once

#include <chrono>
#include <string>
#include <vector>

namespace gloo {
// ProcessGroupGloo.hpp's inline setTimeout calls this (declared only; the shim never calls it).
class Context {
 public:
  void setTimeout(std::chrono::milliseconds timeout);
};
namespace transport {
class Device;
class UnboundBuffer;
}  // namespace transport
namespace rendezvous {
// The interface GlooStore overrides (declarations only; see above).
class Store {
 public:
  virtual ~Store() = default;
  virtual void set(const std::string& key, const std::vector<char>& data) = 0;
  virtual std::vector<char> get(const std::string& key) = 0;
  virtual void wait(const std::vector<std::string>& keys) = 0;
  virtual void wait(const std::vector<std::string>& keys, const std::chrono::milliseconds& timeout) = 0;
};
}  // namespace rendezvous
}  // namespace gloo
