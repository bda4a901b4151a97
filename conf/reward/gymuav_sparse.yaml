name: gymuav_sparse
