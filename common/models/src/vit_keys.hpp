#pragma once
// Private to pp::models: the ViT's key table. Every tensor of a Hugging
// Face folder of one family (name, shape, how a random folder initialises
// it), in the folder's order, from the same key names the loader reads.
// The loader checks the required ones are present (vit.cpp); the random
// writer writes exactly these (vit_random.cpp).

#include <string>
#include <vector>

#include "pp/engine/tensor.hpp"
#include "pp/models/vit.hpp"

namespace pp::models::detail {

struct VitTensor {
  enum class Init { kNormal, kOnes, kZeros, kLayerScale };  // random folders: N(0, 0.02), 1, 0, 0.1
  std::string name;
  engine::Shape shape;
  Init init = Init::kNormal;
  bool required = true;  // false: in HF folders, not read (mask tokens)
};

std::vector<VitTensor> vit_tensor_table(const VitConfig& c);

}  // namespace pp::models::detail
