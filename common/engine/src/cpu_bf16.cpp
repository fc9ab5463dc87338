// Bf16Products (cpu_bf16.hpp): bf16 products of the CPU backend on oneDNN.

#include "cpu_bf16.hpp"

#include <omp.h>

#include <oneapi/dnnl/dnnl.hpp>
#if defined(__AVX512BF16__) && defined(__AVX512F__)
#include <immintrin.h>
#endif
#include <algorithm>
#include <array>
#include <cstdio>
#include <cstring>
#include <unordered_map>
#include <vector>

#include "allocations.hpp"
#include "pp/engine/half.hpp"
#include "pp/util/error.hpp"

namespace pp::engine::detail {

namespace {

using dt = dnnl::memory::data_type;
using dims = dnnl::memory::dims;

// d[0, n) = bf16(s[0, n)), round to nearest even.
void convert_span(const float* s, Bf16* d, int64_t n) {
  int64_t j = 0;
#if defined(__AVX512BF16__) && defined(__AVX512F__)
  for (; j + 16 <= n; j += 16) {
    const __m256bh h = _mm512_cvtneps_pbh(_mm512_loadu_ps(s + j));
    std::memcpy(static_cast<void*>(d + j), &h, sizeof h);
  }
#endif
  for (; j < n; ++j) d[j] = to_bf16(s[j]);
}

// dst[M, K] (dense) = bf16(src[M, K] with row stride lds), rows split over
// the threads (none started for one: see CpuBackend::parallel_for).
void convert_rows(const float* src, int64_t M, int64_t K, int64_t lds, Bf16* dst) {
  const int threads = omp_get_max_threads();
  if (threads <= 1 || M * K < 32768) {
    for (int64_t i = 0; i < M; ++i) convert_span(src + i * lds, dst + i * K, K);
    return;
  }
#pragma omp parallel for schedule(static)
  for (int64_t i = 0; i < M; ++i) convert_span(src + i * lds, dst + i * K, K);
}

// The eltwise post-op of an activation; false for kNone.
bool post_op_of(Activation act, dnnl::algorithm& alg, float& alpha) {
  alpha = 0.0f;
  switch (act) {
    case Activation::kNone: return false;
    case Activation::kGeluExact: alg = dnnl::algorithm::eltwise_gelu_erf; return true;
    case Activation::kGeluTanh: alg = dnnl::algorithm::eltwise_gelu_tanh; return true;
    case Activation::kRelu: alg = dnnl::algorithm::eltwise_relu; return true;
    case Activation::kSilu:
      alg = dnnl::algorithm::eltwise_swish;  // x * sigmoid(alpha x)
      alpha = 1.0f;
      return true;
    case Activation::kMish: alg = dnnl::algorithm::eltwise_mish; return true;
  }
  return false;
}

// The key of a primitive cache: the integers that make its shape.
struct Key {
  std::array<int64_t, 6> v;
  bool operator==(const Key& o) const noexcept { return v == o.v; }
};
struct KeyHash {
  size_t operator()(const Key& k) const noexcept {
    uint64_t h = 1469598103934665603ull;  // FNV-1a over the words
    for (int64_t x : k.v) h = (h ^ static_cast<uint64_t>(x)) * 1099511628211ull;
    return static_cast<size_t>(h);
  }
};

}  // namespace

struct Bf16Products::Impl {
  dnnl::engine eng{dnnl::engine::kind::cpu, 0};
  dnnl::stream strm{eng};

  // A weight packed for the kernels of its (N, K), cached by pointer.
  struct Packed {
    dnnl::memory mem;
    dnnl::memory::desc desc;
    int64_t N = 0, K = 0;
    uint64_t generation = 0;
  };
  std::unordered_map<const float*, Packed> weights;
  Allocations::Listener freed;
  std::vector<uint64_t> freed_now;

  // One primitive per shape, with its argument memories (their data
  // handles are set per call: no memory object is created after warm-up).
  struct Prim {
    dnnl::matmul mm;
    dnnl::memory::desc weights_desc;
    std::unordered_map<int, dnnl::memory> args;
  };
  std::unordered_map<Key, Prim, KeyHash> prims;

  std::vector<Bf16> xconv;  // the converted input
  std::vector<uint8_t> scratch;
  std::string kernel;

  Impl() { Allocations::get().subscribe(&freed); }
  ~Impl() { Allocations::get().unsubscribe(&freed); }

  void evict_freed() {
    Allocations::get().take_freed(&freed, freed_now);
    if (freed_now.empty()) return;
    for (auto it = weights.begin(); it != weights.end();) {
      if (std::find(freed_now.begin(), freed_now.end(), it->second.generation) != freed_now.end()) {
        it = weights.erase(it);
      } else {
        ++it;
      }
    }
  }

  // The layout the kernels of (N, K) take their weights in (oneDNN's
  // brgemm picks it from N and K, not M; a primitive of another M whose
  // layout differed would repack, see weight_for).
  dnnl::memory::desc preferred_layout(int64_t N, int64_t K) {
    const dnnl::memory::desc src({16, K}, dt::bf16, dnnl::memory::format_tag::ab);
    const dnnl::memory::desc wei({K, N}, dt::bf16, dnnl::memory::format_tag::any);
    const dnnl::memory::desc dst({16, N}, dt::f32, dnnl::memory::format_tag::ab);
    return dnnl::matmul::primitive_desc(dnnl::matmul::desc(src, wei, dst), eng).weights_desc();
  }

  // W [N, K] (row-major: the matmul's weights [K, N] with strides {1, K})
  // packed into `layout`.
  dnnl::memory pack(const float* W, int64_t N, int64_t K, const dnnl::memory::desc& layout) {
    const dnnl::memory::desc plain({K, N}, dt::f32, dims{1, K});
    dnnl::memory src(plain, eng, const_cast<float*>(W));
    dnnl::memory dst(layout, eng);
    dnnl::reorder(src, dst).execute(strm, src, dst);
    strm.wait();
    return dst;
  }

  // The packed copy of W in `layout`: cached when W lies in backend memory,
  // nullptr otherwise.
  const Packed* weight_for(const float* W, int64_t N, int64_t K, const dnnl::memory::desc* layout) {
    evict_freed();
    const uint64_t generation = Allocations::get().generation(W);
    if (generation == 0) return nullptr;
    auto it = weights.find(W);
    if (it != weights.end() && it->second.N == N && it->second.K == K && it->second.generation == generation &&
        (layout == nullptr || it->second.desc == *layout)) {
      return &it->second;
    }
    Packed p;
    p.N = N;
    p.K = K;
    p.generation = generation;
    p.desc = layout != nullptr ? *layout : preferred_layout(N, K);
    p.mem = pack(W, N, K, p.desc);
    weights[W] = std::move(p);
    return &weights[W];
  }

  Prim& prim_for(int64_t M, int64_t N, int64_t K, int64_t ldy, bool has_bias, Activation act) {
    const Key key{{M, N, K, ldy, has_bias ? 1 : 0, static_cast<int64_t>(act)}};
    auto it = prims.find(key);
    if (it != prims.end()) return it->second;
    const dnnl::memory::desc src({M, K}, dt::bf16, dnnl::memory::format_tag::ab);
    const dnnl::memory::desc wei({K, N}, dt::bf16, dnnl::memory::format_tag::any);
    const dnnl::memory::desc bias({1, N}, dt::f32, dnnl::memory::format_tag::ab);
    const dnnl::memory::desc dst({M, N}, dt::f32, dims{ldy, 1});
    dnnl::primitive_attr attr;
    attr.set_scratchpad_mode(dnnl::scratchpad_mode::user);
    dnnl::algorithm alg{};
    float alpha = 0.0f;
    if (post_op_of(act, alg, alpha)) {
      dnnl::post_ops po;
      po.append_eltwise(1.0f, alg, alpha, 0.0f);
      attr.set_post_ops(po);
    }
    const auto desc = has_bias ? dnnl::matmul::desc(src, wei, bias, dst) : dnnl::matmul::desc(src, wei, dst);
    dnnl::matmul::primitive_desc pd(desc, attr, eng);
    kernel = pd.impl_info_str();
    Prim p;
    p.mm = dnnl::matmul(pd);
    p.weights_desc = pd.weights_desc();
    const size_t need = pd.scratchpad_desc().get_size();
    if (need > scratch.size()) {
      scratch.resize(need);
      for (auto& [k, other] : prims) other.args.at(DNNL_ARG_SCRATCHPAD).set_data_handle(scratch.data());
    }
    p.args[DNNL_ARG_SRC] = dnnl::memory(pd.src_desc(), eng, DNNL_MEMORY_NONE);
    p.args[DNNL_ARG_WEIGHTS] = dnnl::memory(pd.weights_desc(), eng, DNNL_MEMORY_NONE);
    p.args[DNNL_ARG_DST] = dnnl::memory(pd.dst_desc(), eng, DNNL_MEMORY_NONE);
    if (has_bias) p.args[DNNL_ARG_BIAS] = dnnl::memory(bias, eng, DNNL_MEMORY_NONE);
    p.args[DNNL_ARG_SCRATCHPAD] = dnnl::memory(pd.scratchpad_desc(), eng, scratch.data());
    return prims.emplace(key, std::move(p)).first->second;
  }
};

Bf16Products::Bf16Products() : impl_(std::make_unique<Impl>()) {}
Bf16Products::~Bf16Products() = default;

bool Bf16Products::native(std::string* why) {
  const int isa = static_cast<int>(dnnl::get_effective_cpu_isa());
  const int need = static_cast<int>(dnnl_cpu_isa_avx512_core_bf16);
  if ((isa & need) == need) return true;
  if (why != nullptr) {
    *why = "oneDNN finds no AVX-512 BF16 or AMX on this CPU (effective ISA 0x" + [&] {
      char b[16];
      std::snprintf(b, sizeof b, "%x", static_cast<unsigned>(isa));
      return std::string(b);
    }() + "); bf16 would be emulated, slower than float32";
  }
  return false;
}

bool Bf16Products::prepare(const float* W, int64_t N, int64_t K) {
  try {
    return impl_->weight_for(W, N, K, nullptr) != nullptr;
  } catch (const dnnl::error& e) {
    throw Error(std::string("cpu bf16: packing weight [") + std::to_string(N) + ", " + std::to_string(K) +
                "] failed: " + e.what());
  }
}

void Bf16Products::reserve(int64_t max_rows, int64_t max_k) {
  const size_t need = static_cast<size_t>(std::max<int64_t>(max_rows, 0) * std::max<int64_t>(max_k, 0));
  if (need > impl_->xconv.size()) impl_->xconv.resize(need);
}

bool Bf16Products::linear(const float* x, int64_t M, int64_t K, int64_t ldx, const float* W, const float* b,
                          int64_t N, float* y, int64_t ldy, Activation act) {
  Impl& m = *impl_;
  try {
    Impl::Prim& p = m.prim_for(M, N, K, ldy, b != nullptr, act);
    const Impl::Packed* w = m.weight_for(W, N, K, &p.weights_desc);
    if (w == nullptr) return false;
    reserve(M, K);
    convert_rows(x, M, K, ldx, m.xconv.data());
    p.args.at(DNNL_ARG_SRC).set_data_handle(m.xconv.data());
    p.args.at(DNNL_ARG_WEIGHTS).set_data_handle(w->mem.get_data_handle());
    p.args.at(DNNL_ARG_DST).set_data_handle(y);
    if (b != nullptr) p.args.at(DNNL_ARG_BIAS).set_data_handle(const_cast<float*>(b));
    p.mm.execute(m.strm, p.args);
    m.strm.wait();
    return true;
  } catch (const dnnl::error& e) {
    throw Error(std::string("cpu bf16 linear [") + std::to_string(M) + " x " + std::to_string(K) + "] x [" +
                std::to_string(N) + " x " + std::to_string(K) + "]^T: oneDNN failed: " + e.what());
  }
}

// ------------------------------------------------------------------ attention

namespace {
// Sets the process's OpenMP thread count for a scope: the attention
// primitives are created for one thread (they run inside our parallel
// region, one (batch, head) per thread).
class OmpThreads {
 public:
  explicit OmpThreads(int n) : saved_(omp_get_max_threads()) { omp_set_num_threads(n); }
  ~OmpThreads() { omp_set_num_threads(saved_); }
  OmpThreads(const OmpThreads&) = delete;
  OmpThreads& operator=(const OmpThreads&) = delete;

 private:
  int saved_;
};

}  // namespace

struct Bf16Attention::Impl {
  dnnl::engine eng{dnnl::engine::kind::cpu, 0};
  // One matmul with each thread slot's arguments (data handles set per call).
  struct Product {
    dnnl::matmul mm;
    size_t scratch = 0;
    std::vector<std::unordered_map<int, dnnl::memory>> args;  // per slot
  };
  struct Prim {
    Product qk, pv;
  };
  std::unordered_map<Key, Prim, KeyHash> prims;
  std::vector<Prim*> current;        // per block of the running call
  std::vector<QueryBlock> blocks;    // of the running call
  std::vector<dnnl::stream> streams;  // per slot
  std::vector<std::vector<uint8_t>> scratch;  // per slot
  std::vector<std::vector<Bf16>> probs;       // per slot: P of one block
  std::vector<Bf16> qb, kb, vb;               // q, k, v of the call, dense [rows, heads x head_dim]
  Call call{};

  Product product(const dnnl::memory::desc& src, const dnnl::memory::desc& wei, const dnnl::memory::desc& dst,
                  float scale) {
    dnnl::primitive_attr attr;
    attr.set_scratchpad_mode(dnnl::scratchpad_mode::user);
    if (scale != 1.0f) attr.set_output_scales(0, {scale});
    dnnl::matmul::primitive_desc pd(dnnl::matmul::desc(src, wei, dst), attr, eng);
    Product p;
    p.mm = dnnl::matmul(pd);
    p.scratch = pd.scratchpad_desc().get_size();
    return p;
  }

  // Each slot's argument memories of p, bound to that slot's scratchpad.
  void bind(Product& p, const dnnl::memory::desc& src, const dnnl::memory::desc& wei, const dnnl::memory::desc& dst,
            size_t slots) {
    while (p.args.size() < slots) {
      std::unordered_map<int, dnnl::memory> a;
      a[DNNL_ARG_SRC] = dnnl::memory(src, eng, DNNL_MEMORY_NONE);
      a[DNNL_ARG_WEIGHTS] = dnnl::memory(wei, eng, DNNL_MEMORY_NONE);
      a[DNNL_ARG_DST] = dnnl::memory(dst, eng, DNNL_MEMORY_NONE);
      a[DNNL_ARG_SCRATCHPAD] = dnnl::memory(dnnl::memory::desc({static_cast<int64_t>(p.scratch)}, dt::u8,
                                                               dnnl::memory::format_tag::a),
                                            eng, DNNL_MEMORY_NONE);
      p.args.push_back(std::move(a));
    }
  }

  // The primitives of a query block of `rows` queries against `keys` keys,
  // heads of hd in rows of `width`, output rows of stride ldo. (Memory
  // descriptors are built only when something is made: their dims are
  // vectors, and the per-call path allocates nothing of its own.)
  Prim& prim_for(int64_t rows, int64_t keys, int64_t hd, int64_t width, int64_t ldo, float scale, size_t slots) {
    const Key key{{rows, keys, hd, width, ldo, static_cast<int64_t>(float_bits(scale))}};
    auto it = prims.find(key);
    if (it != prims.end() && it->second.qk.args.size() >= slots && it->second.pv.args.size() >= slots) {
      return it->second;
    }
    // scores [rows, keys] = q [rows, hd] (row stride width) x k^T [hd, keys] (k rows of stride width)
    const dnnl::memory::desc q({rows, hd}, dt::bf16, dims{width, 1});
    const dnnl::memory::desc kt({hd, keys}, dt::bf16, dims{1, width});
    const dnnl::memory::desc s({rows, keys}, dt::f32, dnnl::memory::format_tag::ab);
    // out [rows, hd] (row stride ldo) = P [rows, keys] x v [keys, hd] (row stride width)
    const dnnl::memory::desc pm({rows, keys}, dt::bf16, dnnl::memory::format_tag::ab);
    const dnnl::memory::desc v({keys, hd}, dt::bf16, dims{width, 1});
    const dnnl::memory::desc o({rows, hd}, dt::f32, dims{ldo, 1});
    if (it == prims.end()) {
      OmpThreads one(1);
      Prim p;
      p.qk = product(q, kt, s, scale);
      p.pv = product(pm, v, o, 1.0f);
      it = prims.emplace(key, std::move(p)).first;
    }
    Prim& p = it->second;
    bind(p.qk, q, kt, s, slots);
    bind(p.pv, pm, v, o, slots);
    return p;
  }

  void run(Product& p, int slot, const void* src, const void* wei, void* dst) {
    auto& a = p.args[static_cast<size_t>(slot)];
    a.at(DNNL_ARG_SRC).set_data_handle(const_cast<void*>(src));
    a.at(DNNL_ARG_WEIGHTS).set_data_handle(const_cast<void*>(wei));
    a.at(DNNL_ARG_DST).set_data_handle(dst);
    a.at(DNNL_ARG_SCRATCHPAD).set_data_handle(scratch[static_cast<size_t>(slot)].data());
    p.mm.execute(streams[static_cast<size_t>(slot)], a);
    streams[static_cast<size_t>(slot)].wait();
  }
};

Bf16Attention::Bf16Attention() : impl_(std::make_unique<Impl>()) {}
Bf16Attention::~Bf16Attention() = default;

void Bf16Attention::prepare(const Call& c, const QueryBlock* blocks, size_t count, int threads) {
  Impl& m = *impl_;
  const size_t slots = static_cast<size_t>(std::max(threads, 1));
  const int64_t width = c.heads * c.head_dim;
  try {
    m.call = c;
    while (m.streams.size() < slots) m.streams.emplace_back(m.eng);
    if (m.scratch.size() < slots) m.scratch.resize(slots);
    if (m.probs.size() < slots) m.probs.resize(slots);
    m.current.resize(count);
    m.blocks.assign(blocks, blocks + count);
    size_t scratch = 0, probs = 0;
    for (size_t i = 0; i < count; ++i) {
      Impl::Prim& p = m.prim_for(blocks[i].rows, blocks[i].keys, c.head_dim, width, c.ldo, c.scale, slots);
      m.current[i] = &p;
      scratch = std::max({scratch, p.qk.scratch, p.pv.scratch});
      probs = std::max(probs, static_cast<size_t>(blocks[i].rows * blocks[i].keys));
    }
    for (size_t t = 0; t < slots; ++t) {
      if (m.scratch[t].size() < std::max<size_t>(scratch, 1)) m.scratch[t].resize(std::max<size_t>(scratch, 1));
      if (m.probs[t].size() < probs) m.probs[t].resize(probs);
    }
  } catch (const dnnl::error& e) {
    throw Error(std::string("cpu bf16 attention (") + std::to_string(c.batch) + " x " + std::to_string(c.tq) +
                " queries, " + std::to_string(c.tk) + " keys, " + std::to_string(c.heads) + " heads of " +
                std::to_string(c.head_dim) + "): oneDNN failed: " + e.what());
  }
  const auto grow = [](std::vector<Bf16>& v, int64_t n) {
    if (static_cast<int64_t>(v.size()) < n) v.resize(static_cast<size_t>(n));
  };
  grow(m.qb, c.batch * c.tq * width);
  grow(m.kb, c.batch * c.tk * width);
  grow(m.vb, c.batch * c.tk * width);
  convert_rows(c.q, c.batch * c.tq, width, c.ldq, m.qb.data());
  convert_rows(c.k, c.batch * c.tk, width, c.ldk, m.kb.data());
  convert_rows(c.v, c.batch * c.tk, width, c.ldv, m.vb.data());
}

void Bf16Attention::scores(size_t block, int slot, int64_t b, int64_t h, float* S) {
  Impl& m = *impl_;
  const Call& c = m.call;
  const int64_t width = c.heads * c.head_dim;
  const QueryBlock& blk = m.blocks[block];
  const Bf16* q = m.qb.data() + (b * c.tq + blk.first) * width + h * c.head_dim;
  const Bf16* k = m.kb.data() + (b * c.tk) * width + h * c.head_dim;
  m.run(m.current[block]->qk, slot, q, k, S);
}

void Bf16Attention::weighted_values(size_t block, int slot, int64_t b, int64_t h, const float* P, float* out) {
  Impl& m = *impl_;
  const Call& c = m.call;
  const int64_t width = c.heads * c.head_dim;
  const QueryBlock& blk = m.blocks[block];
  Bf16* pb = m.probs[static_cast<size_t>(slot)].data();
  convert_span(P, pb, blk.rows * blk.keys);
  const Bf16* v = m.vb.data() + (b * c.tk) * width + h * c.head_dim;
  m.run(m.current[block]->pv, slot, pb, v, out);
}

std::string Bf16Products::kernel() const { return impl_->kernel; }
size_t Bf16Products::cached_weights() const noexcept { return impl_->weights.size(); }

}  // namespace pp::engine::detail
