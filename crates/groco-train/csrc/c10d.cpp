// A thin C ABI over libtorch's distributed engine (c10d): a TCPStore, a Gloo process group made on
// it, and the four collectives data-parallel training needs (all-reduce sum, broadcast, barrier,
// with an asynchronous all-reduce for bucketing), plus the store's set/get for the trainer's
// liveness keys; and a gradient reducer that starts each bucket's all-reduce from autograd hooks as
// soon as its gradients are ready, as DDP's does (tch exposes no hooks). See src/distributed/c10d.rs.
//
// Every function catches C++ exceptions and returns 0 / nullptr with a malloc'd message in *err.
// ProcessGroupGloo.hpp declares its class only with this (libtorch itself is built with it).
#define USE_C10D_GLOO 1
#include <ATen/ATen.h>
#include <torch/csrc/distributed/c10d/Backend.hpp>
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>
#include <torch/csrc/distributed/c10d/Work.hpp>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <mutex>
#include <cstring>
#include <string>
#include <vector>

namespace {

char* copy_message(const std::string& s) {
  char* out = static_cast<char*>(std::malloc(s.size() + 1));
  if (out != nullptr) std::memcpy(out, s.c_str(), s.size() + 1);
  return out;
}

template <typename F>
int guarded(char** err, F&& f) {
  try {
    f();
    return 1;
  } catch (const c10::Error& e) {
    *err = copy_message(e.what_without_backtrace());
  } catch (const std::exception& e) {
    *err = copy_message(e.what());
  } catch (...) {
    *err = copy_message("unknown C++ exception");
  }
  return 0;
}

}  // namespace

struct GrocoStore {
  c10::intrusive_ptr<c10d::Store> store;
};

struct GrocoGroup {
  c10::intrusive_ptr<c10d::Backend> backend;
};

struct GrocoWork {
  c10::intrusive_ptr<c10d::Work> work;
  std::vector<at::Tensor> tensors;
};

extern "C" {

void groco_c10d_free_message(char* msg) { std::free(msg); }

// The TCPStore of a group of `world_size` processes at host:port. The server (rank 0) takes over
// `listen_fd`, a socket the caller bound to host:port and listens on (so the store binds only that
// address), and waits for every worker; the others connect, retrying until `timeout_ms`.
GrocoStore* groco_c10d_store_new(const char* host, int port, int world_size, int is_server, int listen_fd,
                                 int64_t timeout_ms, char** err) {
  GrocoStore* out = nullptr;
  guarded(err, [&] {
    c10d::TCPStoreOptions o;
    o.port = static_cast<std::uint16_t>(port);
    o.isServer = is_server != 0;
    o.numWorkers = static_cast<std::size_t>(world_size);
    o.waitWorkers = true;
    o.timeout = std::chrono::milliseconds(timeout_ms);
    if (is_server != 0 && listen_fd >= 0) o.masterListenFd = listen_fd;
    auto store = c10::make_intrusive<c10d::TCPStore>(std::string(host), o);
    out = new GrocoStore{store};
  });
  return out;
}

void groco_c10d_store_free(GrocoStore* s) { delete s; }

int groco_c10d_store_set(GrocoStore* s, const char* key, const uint8_t* value, int64_t len, char** err) {
  return guarded(err, [&] { s->store->set(std::string(key), std::vector<uint8_t>(value, value + len)); });
}

// The value of `key` (malloc'd into *value, its length in *len), waiting up to timeout_ms for it.
int groco_c10d_store_get(GrocoStore* s, const char* key, int64_t timeout_ms, uint8_t** value, int64_t* len,
                         char** err) {
  return guarded(err, [&] {
    s->store->setTimeout(std::chrono::milliseconds(timeout_ms));
    std::vector<uint8_t> v = s->store->get(std::string(key));
    *value = static_cast<uint8_t*>(std::malloc(v.empty() ? 1 : v.size()));
    if (!v.empty()) std::memcpy(*value, v.data(), v.size());
    *len = static_cast<int64_t>(v.size());
  });
}

void groco_c10d_free_bytes(uint8_t* v) { std::free(v); }

// *present = whether `key` is set (no waiting).
int groco_c10d_store_check(GrocoStore* s, const char* key, int* present, char** err) {
  return guarded(err, [&] { *present = s->store->check({std::string(key)}) ? 1 : 0; });
}

// A Gloo process group over the store. Its transport device binds `iface` when given (as
// GLOO_SOCKET_IFNAME), else `hostname` when given, else libtorch's default (the machine's hostname,
// loopback when that does not resolve). Collectives fail after timeout_ms.
GrocoGroup* groco_c10d_gloo_new(GrocoStore* s, int rank, int world_size, const char* hostname, const char* iface,
                                int64_t timeout_ms, char** err) {
  GrocoGroup* out = nullptr;
  guarded(err, [&] {
    auto timeout = std::chrono::milliseconds(timeout_ms);
    auto opts = c10d::ProcessGroupGloo::Options::create(timeout);
    if (iface != nullptr && iface[0] != '\0') {
      opts->devices.push_back(c10d::ProcessGroupGloo::createDeviceForInterface(iface));
    } else if (hostname != nullptr && hostname[0] != '\0') {
      opts->devices.push_back(c10d::ProcessGroupGloo::createDeviceForHostname(hostname));
    } else {
      opts->devices.push_back(c10d::ProcessGroupGloo::createDefaultDevice());
    }
    auto pg = c10::make_intrusive<c10d::ProcessGroupGloo>(s->store, rank, world_size, opts);
    out = new GrocoGroup{pg};
  });
  return out;
}

void groco_c10d_group_free(GrocoGroup* g) { delete g; }

// Starts the in-place sum of one tensor over the group (the caller waits with groco_c10d_work_wait).
GrocoWork* groco_c10d_allreduce_start(GrocoGroup* g, const at::Tensor* t, char** err) {
  GrocoWork* out = nullptr;
  guarded(err, [&] {
    std::vector<at::Tensor> v{*t};
    c10d::AllreduceOptions o;
    o.reduceOp = c10d::ReduceOp::SUM;
    auto w = g->backend->allreduce(v, o);
    out = new GrocoWork{w, v};
  });
  return out;
}

// Waits for `w` (and frees it, whatever the outcome).
int groco_c10d_work_wait(GrocoWork* w, int64_t timeout_ms, char** err) {
  int ok = guarded(err, [&] {
    if (!w->work->wait(std::chrono::milliseconds(timeout_ms))) throw std::runtime_error("the collective was aborted");
  });
  delete w;
  return ok;
}

// Replaces each tensor by rank `root`'s, in place.
int groco_c10d_broadcast(GrocoGroup* g, const at::Tensor* const* ts, int n, int root, int64_t timeout_ms, char** err) {
  return guarded(err, [&] {
    for (int i = 0; i < n; ++i) {
      std::vector<at::Tensor> v{*ts[i]};
      c10d::BroadcastOptions o;
      o.rootRank = root;
      g->backend->broadcast(v, o)->wait(std::chrono::milliseconds(timeout_ms));
    }
  });
}

int groco_c10d_barrier(GrocoGroup* g, int64_t timeout_ms, char** err) {
  return guarded(err, [&] {
    c10d::BarrierOptions o;
    o.timeout = std::chrono::milliseconds(timeout_ms);
    g->backend->barrier(o)->wait(std::chrono::milliseconds(timeout_ms));
  });
}

// Averages the gradients of `params` over the group, overlapping the all-reduces with the backward
// pass. Armed before a backward, each parameter's hook copies its gradient into its bucket; a
// bucket's all-reduce starts once it is full and every bucket before it has started (the same order
// on every rank). finish() starts the rest (parameters without a gradient: zeros), waits, divides by
// the world size and copies the means into the parameters' .grad. The first armed step only records
// the order gradients arrive in; rank 0's order (broadcast) then lays the buckets out.
struct GrocoReducer {
  c10::intrusive_ptr<c10d::Backend> backend;
  std::vector<at::Tensor> params;
  std::vector<unsigned> hooks;
  int64_t bucket_bytes;
  int world;
  std::mutex mu;
  bool armed = false;
  bool built = false;
  std::vector<int64_t> arrival;  // parameter indices in the order their gradients came (first step)
  std::vector<int> bucket_of;
  std::vector<int64_t> offset_of;
  std::vector<at::Tensor> buckets;
  std::vector<int> left;   // per bucket: parameters still to arrive
  std::vector<int> count;  // per bucket: parameters
  std::vector<char> ready;
  std::vector<c10::intrusive_ptr<c10d::Work>> works;
  size_t next = 0;
  std::string launch_error;

  void build(const std::vector<int64_t>& order) {
    size_t n = params.size();
    bucket_of.assign(n, 0);
    offset_of.assign(n, 0);
    std::vector<std::vector<int64_t>> members(1);
    int64_t bytes = 0;
    for (int64_t i : order) {
      int64_t b = params[i].numel() * 4;
      if (bytes > 0 && bytes + b > bucket_bytes) {
        members.emplace_back();
        bytes = 0;
      }
      members.back().push_back(i);
      bytes += b;
    }
    buckets.clear();
    count.clear();
    for (size_t k = 0; k < members.size(); ++k) {
      int64_t off = 0;
      for (int64_t i : members[k]) {
        bucket_of[i] = static_cast<int>(k);
        offset_of[i] = off;
        off += params[i].numel();
      }
      buckets.push_back(at::zeros({off}, at::TensorOptions().dtype(at::kFloat)));
      count.push_back(static_cast<int>(members[k].size()));
    }
    built = true;
  }

  at::Tensor slice(int64_t i) {
    return buckets[bucket_of[i]].narrow(0, offset_of[i], params[i].numel()).view(params[i].sizes());
  }

  void launch_ready() {
    while (next < buckets.size() && left[next] == 0) {
      std::vector<at::Tensor> v{buckets[next]};
      try {
        works[next] = backend->allreduce(v);
      } catch (const std::exception& e) {
        if (launch_error.empty()) launch_error = e.what();
      }
      ++next;
    }
  }

  void arm() {
    std::lock_guard<std::mutex> g(mu);
    armed = true;
    arrival.clear();
    ready.assign(params.size(), 0);
    if (built) {
      left = count;
      works.assign(buckets.size(), c10::intrusive_ptr<c10d::Work>());
      next = 0;
      launch_error.clear();
    }
  }

  void on_grad(int64_t i, const at::Tensor& grad) {
    std::lock_guard<std::mutex> g(mu);
    if (!armed || ready[i]) return;
    ready[i] = 1;
    if (!built) {
      arrival.push_back(i);
      return;
    }
    slice(i).copy_(grad.detach().to(at::kCPU, at::kFloat));
    left[bucket_of[i]] -= 1;
    launch_ready();
  }

  // The first step: rank 0's arrival order (then every parameter it never saw, in index order) lays
  // out the buckets; every bucket is then filled from .grad.
  void build_from_first_step(std::chrono::milliseconds timeout) {
    size_t n = params.size();
    std::vector<int64_t> order = arrival;
    std::vector<char> seen(n, 0);
    for (int64_t i : order) seen[i] = 1;
    for (size_t i = 0; i < n; ++i)
      if (!seen[i]) order.push_back(static_cast<int64_t>(i));
    at::Tensor t = at::tensor(order, at::TensorOptions().dtype(at::kLong));
    std::vector<at::Tensor> v{t};
    c10d::BroadcastOptions o;
    o.rootRank = 0;
    backend->broadcast(v, o)->wait(timeout);
    std::vector<int64_t> rank0(t.data_ptr<int64_t>(), t.data_ptr<int64_t>() + n);
    build(rank0);
    left = count;
    works.assign(buckets.size(), c10::intrusive_ptr<c10d::Work>());
    next = 0;
    for (size_t i = 0; i < n; ++i) {
      if (!ready[i]) continue;
      slice(i).copy_(params[i].grad().detach().to(at::kCPU, at::kFloat));
    }
  }

  void finish(std::chrono::milliseconds timeout) {
    std::lock_guard<std::mutex> g(mu);
    armed = false;
    if (!built) build_from_first_step(timeout);
    for (size_t i = 0; i < params.size(); ++i) {
      if (ready[i]) continue;
      slice(i).zero_();
      left[bucket_of[i]] -= 1;
    }
    // Buckets whose gradients arrived before the reducer was built (first step), or are all here.
    for (size_t k = next; k < buckets.size(); ++k) left[k] = 0;
    launch_ready();
    if (!launch_error.empty()) throw std::runtime_error(launch_error);
    for (auto& w : works) {
      if (w) w->wait(timeout);
    }
    for (auto& b : buckets) b.div_(static_cast<double>(world));
    for (size_t i = 0; i < params.size(); ++i) {
      if (!ready[i]) continue;
      at::Tensor grad = params[i].grad();
      grad.copy_(slice(i));
    }
  }
};

GrocoReducer* groco_c10d_reducer_new(GrocoGroup* g, const at::Tensor* const* ps, int n, int world,
                                     int64_t bucket_bytes, char** err) {
  GrocoReducer* out = nullptr;
  guarded(err, [&] {
    auto* r = new GrocoReducer();
    r->backend = g->backend;
    r->world = world;
    r->bucket_bytes = bucket_bytes;
    for (int i = 0; i < n; ++i) r->params.push_back(*ps[i]);
    for (int i = 0; i < n; ++i) {
      r->hooks.push_back(r->params[i].register_hook([r, i](at::Tensor grad) { r->on_grad(i, grad); }));
    }
    out = r;
  });
  return out;
}

void groco_c10d_reducer_arm(GrocoReducer* r) { r->arm(); }

int groco_c10d_reducer_finish(GrocoReducer* r, int64_t timeout_ms, char** err) {
  return guarded(err, [&] { r->finish(std::chrono::milliseconds(timeout_ms)); });
}

void groco_c10d_reducer_free(GrocoReducer* r) {
  try {
    for (size_t i = 0; i < r->params.size(); ++i) r->params[i].remove_hook(r->hooks[i]);
  } catch (...) {
  }
  delete r;
}

}  // extern "C"
