// A Pinocchio model from its text serialisation (pinocchio.Model.saveToString() in Python), in a file of its
// own: boost serialisation's headers are the slowest part of the build, and only this file needs them.
#include "model_text.hpp"

#include <pinocchio/serialization/model.hpp>

namespace rs_ocp {

pinocchio::Model model_from_text(const std::string& text) {
  pinocchio::Model model;
  model.loadFromString(text);
  return model;
}

}  // namespace rs_ocp
