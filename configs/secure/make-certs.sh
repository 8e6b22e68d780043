# Test certificates for configs/secure: one private CA, the router's certificate for its
# address, and one client certificate per identity (its CN is what the router's access
# control matches). Run in the folder lfd runs in: it writes certs/. Real deployments keep
# the CA key offline and give each machine only its own key.
set -eu
ROUTER_HOST="${ROUTER_HOST:-127.0.0.1}"
IDENTITIES="${IDENTITIES:-interpolator planner robot}"
mkdir -p certs
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days 365 \
    -subj "/CN=lfd-ca" -keyout certs/ca.key -out certs/ca.pem 2>/dev/null
sign() {  # sign NAME EXTENSIONS: certs/NAME.key and certs/NAME.pem, CN=NAME
    openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -subj "/CN=$1" \
        -keyout "certs/$1.key" -out "certs/$1.csr" 2>/dev/null
    printf "%s\n" "$2" > "certs/$1.ext"
    openssl x509 -req -days 365 -in "certs/$1.csr" -CA certs/ca.pem -CAkey certs/ca.key \
        -CAcreateserial -extfile "certs/$1.ext" -out "certs/$1.pem" 2>/dev/null
    rm "certs/$1.csr" "certs/$1.ext"
}
sign router "subjectAltName=IP:$ROUTER_HOST
extendedKeyUsage=serverAuth"
for name in $IDENTITIES; do
    sign "$name" "extendedKeyUsage=clientAuth"
done
chmod 600 certs/*.key
